"""How close a causal filter that knows the bench's stroke model gets to the true path.

The UKF goal of issue 5 (RMS at most half the raw measurement's at every speed) is met at slow
speed only. This experiment asks whether knowing how `farhand bench filter` makes its strokes
would close the gap: every stroke starts from rest and follows a minimum-jerk profile s(tau)
(Flash and Hogan 1985), along a straight line or a semicircle of 100 mm radius. At each sample
during a stroke the estimator fits, by least squares on every sample since 0.15 s before the
stroke's start (so the rest before it pins the start), the model

    p(t) = p0 + sum_k C_k s((t - t0) / T)^k,   k = 1..K

(K = 1 for lines, which is exact; K = 3 or 4 for the semicircle, whose coordinates are not
polynomials in s) with the start p0 known to 0.03 mm (the rest estimate), the coefficients C_k
solved linearly and (t0, T) by Nelder-Mead from the previous sample's fit and the best points of
a coarse grid. It then reports the position error at that sample (3-D RMS, mm) against the raw
measurement's, overall and by fifths of the stroke, with the bench's noise (0.4 mm per axis
while moving, 0.2 mm at rest) at 90 Hz.

This is an upper bound on what such a model buys, not a filter to ship: it knows the stroke's
shape class and its start exactly, costs milliseconds per sample and would fail on a hand that
does anything else. Run: `python3 perception/experiments/stroke_fit.py 0.2 line:1 arc:3 arc:4`
(mean speed in m/s, then shape:K pairs; numpy and scipy from PyPI). Figures of the run behind
the closing note of stop 24 (seed 1, 6 strokes per row): medium 0.1 m/s line 0.53x raw,
arc (K = 4) 0.74x; fast 0.2 m/s line 0.62x, arc (K = 3) 1.24x, arc (K = 4) 0.83x; the first
fifth of every stroke is no better than raw (the start of a minimum-jerk stroke pins neither its
length nor its duration).
"""

import sys

import numpy as np
from scipy.optimize import minimize

RATE_HZ = 90.0
SIGMA_MOVING_M = 0.4e-3
SIGMA_REST_M = 0.2e-3


def min_jerk(u):
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10 - 15 * u + 6 * u * u)


def stroke(rng, shape, speed):
    """The true path of one stroke starting at t = 0 from the origin, and its duration."""
    if shape == "line":
        length = 0.11
        duration = length / speed
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        return (lambda t: np.outer(min_jerk(t / duration), d * length)), duration
    radius = 0.1
    duration = np.pi * radius / speed

    def truth(t):
        a = np.pi * (1 - min_jerk(t / duration))
        return np.stack([radius + radius * np.cos(a), 0 * a, radius * np.sin(a)], 1)

    return truth, duration


def run(rng, shape, speed, k_max, strokes=6):
    errs, raws, phase = [], [], []
    for _ in range(strokes):
        truth, duration = stroke(rng, shape, speed)
        t = np.arange(-0.5, duration + 0.3, 1 / RATE_HZ) + rng.uniform(-1e-3, 1e-3)
        moving = (t > 0) & (t < duration)
        sigma = np.where(moving[:, None], SIGMA_MOVING_M, SIGMA_REST_M)
        z = truth(t) + rng.normal(size=(len(t), 3)) * sigma
        p0 = rng.normal(size=3) * 0.03e-3
        x = None
        for n in range(len(t)):
            tn = t[n]
            if not moving[n]:
                continue
            zz = z[: n + 1] - p0
            tt = t[: n + 1]

            def fit(prm):
                t0, log_t = prm
                s = min_jerk((tt - t0) / np.exp(log_t))
                basis = np.stack([s**k for k in range(1, k_max + 1)], 1)
                coef = np.linalg.lstsq(basis, zz, rcond=None)[0]
                return ((basis @ coef - zz) ** 2).sum(), basis[-1] @ coef

            if x is None:
                x = np.array([tn - 0.05, np.log(0.6)])
            grid = []
            for t0 in np.arange(tn - 1.5, tn, 0.05):
                for log_t in np.linspace(np.log(0.2), np.log(4), 12):
                    if np.exp(log_t) >= tn - t0:
                        grid.append((fit((t0, log_t))[0], t0, log_t))
            grid.sort()
            best = None
            for start in [x] + [np.array(g[1:]) for g in grid[:2]]:
                res = minimize(
                    lambda p: fit(p)[0] / SIGMA_MOVING_M**2,
                    start,
                    method="Nelder-Mead",
                    options=dict(xatol=1e-4, fatol=1e-3),
                )
                if best is None or res.fun < best.fun:
                    best = res
            x = best.x
            true_p = truth(np.array([tn]))[0]
            errs.append(((fit(x)[1] + p0 - true_p) ** 2).sum())
            raws.append(((z[n] - true_p) ** 2).sum())
            phase.append(tn / duration)
    errs, phase = np.array(errs), np.array(phase)
    fifths = [np.sqrt(errs[(phase >= a) & (phase < a + 0.2)].mean()) * 1e3 for a in np.arange(0, 1, 0.2)]
    return np.sqrt(errs.mean()) * 1e3, np.sqrt(np.mean(raws)) * 1e3, fifths


def main():
    speed = float(sys.argv[1])
    rng = np.random.default_rng(1)
    for arg in sys.argv[2:]:
        shape, k = arg.split(":")
        est, raw, fifths = run(rng, shape, speed, int(k))
        print(
            f"{shape} K={k} {speed} m/s: fit {est:.3f} mm, raw {raw:.3f} mm, ratio {est / raw:.3f};"
            " by fifth of the stroke " + " ".join(f"{f:.3f}" for f in fifths),
            flush=True,
        )


if __name__ == "__main__":
    main()
