/* 2nd-order LADRC (ZOH current observer, 1 kHz) on eq. 3.7 with a +-20 pulse disturbance,
 * hand-vectorized over a batch of b0 values (structure of arrays: the inner loop runs over the
 * batch, the outer over time), classic RK4 plant step, ISE accumulated online.  The same
 * arithmetic as the per-step Python loop in benchmarks/bench_sweep.py.  Built and called by
 * that script through ctypes: gcc -O3 -march=native -shared -fPIC. */
#include <math.h>
#include <stdlib.h>

/* sig = [step time, pulse amplitude, period, width (fraction), delay]: a bipolar PulseTrain */
static float pulse(float t, const float *sig) {
  if (t < sig[4]) return 0.0f;
  float c = (t - sig[4]) / sig[2];
  float n = floorf(c);
  if (c - n >= sig[3]) return 0.0f;
  return (((long)n) % 2 == 0) ? sig[1] : -sig[1];
}

int ladrc_eq37(int n, int steps, float dt, const float *b0, const float *Ad, const float *Bd,
               const float *L, float k1, float k2, const float *sig, float *ise_out) {
  float *x0 = calloc(n, 4), *x1 = calloc(n, 4), *h0 = calloc(n, 4), *h1 = calloc(n, 4),
        *h2 = calloc(n, 4), *u = calloc(n, 4), *ise = calloc(n, 4);
  if (!x0 || !x1 || !h0 || !h1 || !h2 || !u || !ise) return -1;
  for (int k = 0; k < steps; k++) {
    const float t = k * dt;
    const float r = t >= sig[0] ? 1.0f : 0.0f;
    const float w = pulse(t, sig), wm = pulse(t + 0.5f * dt, sig), we = pulse(t + dt, sig);
#pragma GCC ivdep
    for (int i = 0; i < n; i++) {
      const float bu = b0[i] * u[i];
      const float xb0 = Ad[0] * h0[i] + Ad[1] * h1[i] + Ad[2] * h2[i] + Bd[0] * bu;
      const float xb1 = Ad[4] * h1[i] + Ad[5] * h2[i] + Bd[1] * bu;
      const float xb2 = Ad[8] * h2[i] + Bd[2] * bu;
      const float e = x0[i] - xb0;
      const float a0 = xb0 + L[0] * e, a1 = xb1 + L[1] * e, a2 = xb2 + L[2] * e;
      h0[i] = a0; h1[i] = a1; h2[i] = a2;
      const float uu = (k1 * (r - a0) - k2 * a1 - a2) / b0[i];
      u[i] = uu;
      const float X0 = x0[i], X1 = x1[i];
      const float ka0 = X1, ka1 = X1 * X1 * X1 + X0 + w + uu;
      float y0 = X0 + 0.5f * dt * ka0, y1 = X1 + 0.5f * dt * ka1;
      const float kb0 = y1, kb1 = y1 * y1 * y1 + y0 + wm + uu;
      y0 = X0 + 0.5f * dt * kb0; y1 = X1 + 0.5f * dt * kb1;
      const float kc0 = y1, kc1 = y1 * y1 * y1 + y0 + wm + uu;
      y0 = X0 + dt * kc0; y1 = X1 + dt * kc1;
      const float kd0 = y1, kd1 = y1 * y1 * y1 + y0 + we + uu;
      const float n0 = X0 + dt / 6 * (ka0 + 2 * kb0 + 2 * kc0 + kd0);
      x0[i] = n0;
      x1[i] = X1 + dt / 6 * (ka1 + 2 * kb1 + 2 * kc1 + kd1);
      const float er = r - X0;
      ise[i] += er * er * dt;
    }
  }
  for (int i = 0; i < n; i++) ise_out[i] = ise[i];
  free(x0); free(x1); free(h0); free(h1); free(h2); free(u); free(ise);
  return 0;
}
