  @NAME@_incref();
  @W@_mem = @NAME@_checkout();
  if (@W@_mem < 0) flag = 1;
