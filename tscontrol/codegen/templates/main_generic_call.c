  {
    static @W@_in in_@NAME@;
    static @W@_out out_@NAME@;
    flag |= @W@(&in_@NAME@, &out_@NAME@);
    printf("@NAME@: @FIRST@[0] = %g\n", (double)@REF@);
  }
