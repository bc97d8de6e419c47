  if (!strcmp(argv[1], "@NAME@")) {
    int i;
    for (i = 0; i < @K@; ++i) @W@(&in_@NAME@[i], &out_@NAME@);  /* warm-up (lazy binding, caches) */
    TSC_MARK();
    for (i = 0; i < @K@; ++i) {
      if (@W@(&in_@NAME@[i], &out_@NAME@)) return 3;
      TSC_MARK();
    }
    return 0;
  }
