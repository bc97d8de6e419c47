static const @W@_in in_@NAME@[@K@] = {
@ROWS@
};
static @W@_out out_@NAME@;

