#!/usr/bin/env python3
"""Writes hand.csv: the scripted hand of a simulated kinesthetic take on the qbDelta.

The hand drags the platform from A to B, pauses, to C, pauses, back towards A, and rests:
three motions separated by two pauses (so `pliant record` labels them soft, stiff, soft). The
simulated hand brings the platform to A when the plant's free run starts and holds it there
until a take starts; the path then starts moving at once. Each
motion is a minimum-jerk move; a small seeded tremor (0.3 mm standard deviation, low-passed) is
added everywhere. Base frame of the Delta, z up, metres; sampled at 100 Hz.

With the argument `chain`, hand-chain.csv instead: the tip of configs/exp2-3dof.toml's chain
(vertical x-y plane, z = 0) from its start pose through two motions with a 0.9 s pause (soft, stiff).

Usage: python3 configs/teach/make_hand.py > configs/teach/hand.csv
       python3 configs/teach/make_hand.py chain > configs/teach/hand-chain.csv
"""
import random
import sys

random.seed(11)
if sys.argv[1:] == ["chain"]:
    A = (0.264, -0.047, 0.0)
    B = (0.220, 0.030, 0.0)
    C = (0.180, -0.060, 0.0)
    legs = [(A, B, 1.5), (B, None, 0.9), (B, C, 1.5), (C, None, 0.5)]
else:
    A = (-0.030, -0.020, -0.150)
    B = (0.030, -0.020, -0.140)
    C = (0.020, 0.030, -0.155)
    D = (-0.020, 0.020, -0.150)
    # (from, to, duration s); None: a rest at `from`.
    legs = [(A, B, 1.5), (B, None, 0.9), (B, C, 1.5), (C, None, 0.9), (C, D, 1.3), (D, None, 0.6)]
dt = 0.01
print("t_s,x_m,y_m,z_m")
t = 0.0
tremor = [0.0, 0.0, 0.0]
for start, end, duration in legs:
    steps = int(round(duration / dt))
    for k in range(steps):
        u = k / steps
        s = 10 * u**3 - 15 * u**4 + 6 * u**5
        p = start if end is None else tuple(a + s * (b - a) for a, b in zip(start, end))
        tremor = [0.9 * w + 0.1 * random.gauss(0.0, 0.0013) for w in tremor]
        z = p[2] + tremor[2] if p[2] != 0.0 else 0.0
        print(f"{t:.3f},{p[0] + tremor[0]:.6f},{p[1] + tremor[1]:.6f},{z:.6f}")
        t += dt
p = legs[-1][0]
print(f"{t:.3f},{p[0]:.6f},{p[1]:.6f},{p[2]:.6f}")
