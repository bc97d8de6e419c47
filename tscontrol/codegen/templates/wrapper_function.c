/* @SIGNATURE@ */
static const casadi_real *@W@_arg[@UP@_SZ_ARG];
static casadi_real *@W@_res[@UP@_SZ_RES];
static casadi_int @W@_iw[@UP@_SZ_IW > 0 ? @UP@_SZ_IW : 1];
static casadi_real @W@_w[@UP@_SZ_W > 0 ? @UP@_SZ_W : 1];
static int @W@_mem = 0;

int @W@(const @W@_in *in, @W@_out *out) {
@ARGS@
  return @NAME@(@W@_arg, @W@_res, @W@_iw, @W@_w, @W@_mem);
}

