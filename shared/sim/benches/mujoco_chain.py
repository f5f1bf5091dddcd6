#!/usr/bin/env python3
"""MuJoCo reference timing for one 1 ms RK4 step of a planar 3-link elastic chain.

What is modelled
----------------
A planar serial chain of 3 rigid links hanging in the vertical x-y plane.
Gravity is 9.81 m/s^2 along -y and all three hinge axes are along z.

* Each link is 0.09 m long, has mass 0.25 kg, and has its centre of mass at
  the link midpoint. The links hang along -y when the joint angles are zero.
* Inertia about the COM is that of a slender rod lying along the link (y)
  axis: Izz = Ixx = m l^2 / 12 = 1.6875e-4 kg m^2, and a small 1e-6 kg m^2
  about the rod axis (y). The brief asked for small values about both x and
  y, but MuJoCo rejects any body whose principal inertias break the triangle
  inequality (A + B >= C). The values used here are the physically correct
  ones for a rod. With only z hinges the dynamics depend on Izz alone, so
  Ixx and Iyy do not change the motion.
* Each hinge has damping 0.02 N m s/rad and a linear spring of
  1.0 N m/rad with its rest angle at 0. This is a linear stand-in for the
  nonlinear qbmove elastic joints in the Pliant simulator.
* No actuators (ctrl-free). The chain swings freely from the initial angles
  (0.26, -0.26, 0.26) rad, so the benchmark measures only the multibody
  dynamics and the integrator, with no actuator model.
* No geoms by default. Contacts are disabled (<flag contact="disable"/>), so
  geoms would only add pose bookkeeping. ``--geoms`` adds capsules that
  cannot collide, to show how much that bookkeeping costs.
* timestep = 0.001 s, integrator = "RK4" (classic 4-stage Runge-Kutta).

Why it is comparable
--------------------
The Pliant simulator advances the same kind of system (planar 3-link serial
chain, vertical plane, gravity along -y, z hinges, elastic joints) by one
1 ms control step with RK4. This script times MuJoCo's ``mj_step`` with
RK4 at the same 1 ms step on the same machine, which gives a per-step
reference cost. Differences that remain: MuJoCo's springs here are linear
instead of qbmove-nonlinear, and MuJoCo has no motor or actuator dynamics
in this model. Both make the MuJoCo side, if anything, slightly cheaper.

How it is timed
---------------
``mujoco.mj_step(m, d, nstep=N)`` runs the N steps inside the C library, so
the Python interpreter adds only one call per repetition and no per-step
overhead. After a warm-up, each repetition resets the state to the same
initial condition (mj_resetData, set qpos, mj_forward) and then times N
steps with time.perf_counter_ns. The script reports each repetition's time
per step in microseconds, plus the median and the minimum. On a busy
machine the minimum is the better estimate of the uncontended cost.

How to run
----------
From the repository root (needs ``pip install mujoco``)::

    python3 shared/sim/benches/mujoco_chain.py
    python3 shared/sim/benches/mujoco_chain.py --reps 7 --steps 200000
    python3 shared/sim/benches/mujoco_chain.py --json-only

The last line of the output is always one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time

try:
    import mujoco
except ImportError:  # pragma: no cover - environment guard
    sys.stderr.write("mujoco is not installed: pip install mujoco\n")
    sys.exit(2)

LINK_LENGTH = 0.09  # m
LINK_MASS = 0.25  # kg
N_LINKS = 3
DAMPING = 0.02  # N m s / rad
STIFFNESS = 1.0  # N m / rad (linear stand-in for qbmove springs)
TIMESTEP = 0.001  # s
INITIAL_QPOS = (0.26, -0.26, 0.26)  # rad
I_ROD = LINK_MASS * LINK_LENGTH**2 / 12.0  # slender rod about its COM
I_AXIAL = 1e-6  # small positive inertia about the rod axis


def build_mjcf(with_geoms: bool = False) -> str:
    """Return the MJCF text for the 3-link chain."""
    half = LINK_LENGTH / 2.0
    inertial = (
        f'<inertial pos="0 {-half:g} 0" mass="{LINK_MASS:g}" '
        f'diaginertia="{I_ROD:.6g} {I_AXIAL:g} {I_ROD:.6g}"/>'
    )
    geom = (
        f'<geom type="capsule" fromto="0 0 0 0 {-LINK_LENGTH:g} 0" size="0.005" '
        f'contype="0" conaffinity="0" mass="0"/>'
        if with_geoms
        else ""
    )

    # Nested bodies: body i+1 sits at the distal end of link i.
    body_xml = ""
    for i in reversed(range(N_LINKS)):
        pos = "0 0 0" if i == 0 else f"0 {-LINK_LENGTH:g} 0"
        body_xml = (
            f'<body name="link{i + 1}" pos="{pos}">'
            f'<joint name="j{i + 1}" type="hinge" axis="0 0 1"/>'
            f"{inertial}{geom}{body_xml}</body>"
        )

    return f"""<mujoco model="pliant_3link_chain">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{TIMESTEP:g}" integrator="RK4" gravity="0 -9.81 0">
    <flag contact="disable"/>
  </option>
  <default>
    <joint damping="{DAMPING:g}" stiffness="{STIFFNESS:g}" springref="0"/>
  </default>
  <worldbody>
    {body_xml}
  </worldbody>
</mujoco>
"""


def reset(m: "mujoco.MjModel", d: "mujoco.MjData") -> None:
    mujoco.mj_resetData(m, d)
    d.qpos[:] = INITIAL_QPOS
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)


def time_rep(m: "mujoco.MjModel", d: "mujoco.MjData", steps: int) -> float:
    """Reset, run `steps` mj_step calls in C, return microseconds per step."""
    reset(m, d)
    t0 = time.perf_counter_ns()
    mujoco.mj_step(m, d, nstep=steps)
    t1 = time.perf_counter_ns()
    if not all(math.isfinite(x) and abs(x) < 1e6 for x in d.qpos):  # NaN / blow-up guard
        raise RuntimeError(f"state diverged: qpos={list(d.qpos)}")
    return (t1 - t0) / 1e3 / steps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--reps", type=int, default=7, help="timed repetitions (default 7)")
    ap.add_argument("--steps", type=int, default=200_000, help="mj_step calls per repetition (default 200000)")
    ap.add_argument("--warmup", type=int, default=20_000, help="untimed warm-up steps (default 20000)")
    ap.add_argument("--geoms", action="store_true", help="add non-colliding capsule geoms (off by default)")
    ap.add_argument("--json-only", action="store_true", help="print only the JSON line")
    args = ap.parse_args(argv)
    if args.reps < 1 or args.steps < 1:
        ap.error("--reps and --steps must be >= 1")

    m = mujoco.MjModel.from_xml_string(build_mjcf(args.geoms))
    d = mujoco.MjData(m)
    assert m.nq == N_LINKS and m.nv == N_LINKS and m.nu == 0
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4

    reset(m, d)
    mujoco.mj_step(m, d, nstep=max(args.warmup, 1))

    reps = [time_rep(m, d, args.steps) for _ in range(args.reps)]
    med = statistics.median(reps)
    mn = min(reps)

    result = {
        "mujoco_version": mujoco.__version__,
        "model": "planar 3-link hinge chain, l=0.09 m, m=0.25 kg, k=1.0 N m/rad, c=0.02 N m s/rad",
        "integrator": "RK4",
        "timestep_s": float(m.opt.timestep),
        "contacts": "disabled",
        "actuators": 0,
        "geoms": bool(args.geoms),
        "timing": "mj_step(m, d, nstep=steps) in C, perf_counter_ns",
        "steps_per_rep": args.steps,
        "us_per_step_median": round(med, 4),
        "us_per_step_min": round(mn, 4),
        "reps": [round(r, 4) for r in reps],
        "python": platform.python_version(),
        "machine": platform.machine(),
    }

    if not args.json_only:
        print(
            f"MuJoCo {mujoco.__version__} RK4 dt=1 ms, 3-hinge chain"
            f"{' (+geoms)' if args.geoms else ''}: {args.reps} reps x {args.steps} steps, "
            f"median {med:.3f} us/step, min {mn:.3f} us/step "
            f"(reps: {', '.join(f'{r:.3f}' for r in reps)})"
        )
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
