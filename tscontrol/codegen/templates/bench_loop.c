  {
    long b, i, j = 0;
    for (i = 0; i < batch; ++i) { @W@(&in_@NAME@[i % @K@], &out_@NAME@); }  /* warm-up */
    for (b = 0; b < nb; ++b) {
      double t0 = now_ns();
      for (i = 0; i < batch; ++i) {
        @W@(&in_@NAME@[j], &out_@NAME@);
        if (++j == @K@) j = 0;
      }
      batch_ns[b] = (now_ns() - t0) / (double)batch;
      sink += (double)@REF@;
    }
    report("@NAME@", nb, nb * batch);
  }
