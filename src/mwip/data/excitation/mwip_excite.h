/* Identification excitation for a balancing controller: PRBS and chirp torques added to
 * the controller's output (mwip, docs/identification.md). C99, no dependencies beyond
 * <math.h> and <stdint.h>; the caller owns the state structs (no globals, no heap).
 *
 * Per control period, after the controller has computed u_r, u_l:
 *     double e_c = mwip_prbs_next(&common);        common mode, N m
 *     double e_d = mwip_prbs_next(&differential);  differential, N m
 *     u_r += e_c + e_d;  u_l += e_c - e_d;
 * then clip to the drive's limit and LOG THE TORQUE ACTUALLY APPLIED. The sequences are
 * those of mwip.identify.PRBS and mwip.identify.Chirp with the same arguments.
 */
#ifndef MWIP_EXCITE_H
#define MWIP_EXCITE_H

#include <stdint.h>

/* Pseudo-random binary sequence: +-amplitude, a new bit every `hold` periods, from a
 * 16-bit maximal-length Galois LFSR (x^16 + x^14 + x^13 + x^11 + 1, period 65535 bits). */
typedef struct {
    double amplitude; /* N m */
    uint32_t hold;    /* control periods per bit, >= 1 */
    uint16_t lfsr;    /* register, never 0 */
    uint32_t count;   /* periods left on the current bit */
    double value;     /* current output, N m */
} mwip_prbs;

void mwip_prbs_init(mwip_prbs *s, double amplitude, uint32_t hold, uint16_t seed);
double mwip_prbs_next(mwip_prbs *s);

/* Linear chirp amplitude * sin(2 pi (f0 tau + (f1 - f0) tau^2 / (2 period))), tau the time
 * since the start of the current sweep, repeated every `period` seconds. */
typedef struct {
    double amplitude;       /* N m */
    double f0, f1;          /* Hz */
    double period;          /* s, one sweep */
    double sampling_period; /* s */
    uint32_t k;             /* periods since the start of the sweep */
    uint32_t n_sweep;       /* periods per sweep */
} mwip_chirp;

void mwip_chirp_init(mwip_chirp *s, double amplitude, double f0, double f1, double period,
                     double sampling_period);
double mwip_chirp_next(mwip_chirp *s);

#endif /* MWIP_EXCITE_H */
