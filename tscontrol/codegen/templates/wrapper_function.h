/* ---- @SIGNATURE@ ---- */
#define @UP@_SZ_ARG @SZ_ARG@
#define @UP@_SZ_RES @SZ_RES@
#define @UP@_SZ_IW @SZ_IW@
#define @UP@_SZ_W @SZ_W@
typedef struct {
@IN_FIELDS@
} @W@_in;
typedef struct {
@OUT_FIELDS@
} @W@_out;
/* Evaluate @NAME@: reads *in, writes *out; returns 0 on success. */
int @W@(const @W@_in *in, @W@_out *out);

