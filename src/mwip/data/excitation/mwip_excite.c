/* Identification excitation: see mwip_excite.h. */
#include "mwip_excite.h"

#include <math.h>

static const double MWIP_TWO_PI = 6.283185307179586;

static uint16_t mwip_lfsr_step(uint16_t x) {
    uint16_t lsb = (uint16_t)(x & 1u);
    x = (uint16_t)(x >> 1);
    if (lsb) {
        x ^= 0xB400u;
    }
    return x;
}

void mwip_prbs_init(mwip_prbs *s, double amplitude, uint32_t hold, uint16_t seed) {
    s->amplitude = amplitude;
    s->hold = hold ? hold : 1u;
    s->lfsr = seed ? seed : 1u;
    s->count = 0u;
    s->value = 0.0;
}

double mwip_prbs_next(mwip_prbs *s) {
    if (s->count == 0u) {
        s->lfsr = mwip_lfsr_step(s->lfsr);
        s->value = (s->lfsr & 1u) ? s->amplitude : -s->amplitude;
        s->count = s->hold;
    }
    s->count--;
    return s->value;
}

void mwip_chirp_init(mwip_chirp *s, double amplitude, double f0, double f1, double period,
                     double sampling_period) {
    s->amplitude = amplitude;
    s->f0 = f0;
    s->f1 = f1;
    s->period = period;
    s->sampling_period = sampling_period;
    s->k = 0u;
    s->n_sweep = (uint32_t)floor(period / sampling_period + 0.5);
    if (s->n_sweep == 0u) {
        s->n_sweep = 1u;
    }
}

double mwip_chirp_next(mwip_chirp *s) {
    double tau = (double)s->k * s->sampling_period;
    double phase = s->f0 * tau + (s->f1 - s->f0) * tau * tau / (2.0 * s->period);
    s->k++;
    if (s->k >= s->n_sweep) {
        s->k = 0u;
    }
    return s->amplitude * sin(MWIP_TWO_PI * phase);
}
