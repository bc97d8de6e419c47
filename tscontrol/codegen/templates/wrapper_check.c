  if (@NAME@_work(&a, &r, &iw, &w)) return @K@;
  if (a > @UP@_SZ_ARG || r > @UP@_SZ_RES || iw > (@UP@_SZ_IW > 0 ? @UP@_SZ_IW : 1) || w > (@UP@_SZ_W > 0 ? @UP@_SZ_W : 1)) return @K@;
