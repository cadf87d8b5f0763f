"""Write a model folder (docs/MODELS.md) from a plain CasADi script: a planar 2-joint arm with 4 muscles.

The arm is not fittsctl's built-in one: a shoulder and an elbow, each crossed by one flexor and one
extensor with a constant moment arm, whose force is the maximal isometric force times the activation (no
force-length or force-velocity curves), and viscous joint damping. It shows what a model folder needs:
the dynamics ``f(x, u, p)``, the hand position ``h(q, p)`` and the segment points ``s(q, p)``, saved with
``casadi.Function.save``, each parameter a scalar input named as in ``model.yaml``, which gives the names,
ranges and parameter values.

Run: ``python examples/models/write_two_joint_model.py DIR`` (then ``fittsctl plan configs/reach.yaml --model
DIR/model.yaml --set start.hand=[0.0,0.3]``, or a task whose ``model:`` is ``DIR/model.yaml``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import casadi as ca
import yaml

PARAMETERS = {  # units: kg, m, kg m^2, N, m, N m s/rad
    "m1": 1.4, "m2": 1.0, "l1": 0.30, "l2": 0.33, "lc1": 0.11, "lc2": 0.16, "I1": 0.00806, "I2": 0.0194,
    "shoulder_flexor_force": 700.0, "shoulder_extensor_force": 500.0, "elbow_flexor_force": 600.0, "elbow_extensor_force": 450.0,
    "shoulder_moment_arm": 0.04, "elbow_moment_arm": 0.025, "damping": 0.05,
}
MUSCLES = ["shoulder_flexor", "shoulder_extensor", "elbow_flexor", "elbow_extensor"]


def segment_points(q: ca.SX, p: dict[str, ca.SX]) -> ca.SX:
    elbow = ca.vertcat(p["l1"] * ca.cos(q[0]), p["l1"] * ca.sin(q[0]))
    hand = elbow + ca.vertcat(p["l2"] * ca.cos(q[0] + q[1]), p["l2"] * ca.sin(q[0] + q[1]))
    return ca.horzcat(ca.DM.zeros(2), elbow, hand)


def dynamics(x: ca.SX, u: ca.SX, p: dict[str, ca.SX]) -> ca.SX:
    """Two rigid segments in the horizontal plane (Lagrange, inertias about the centres of mass) under the
    muscle torques and joint damping."""
    q, dq = x[0:2], x[2:4]
    m1, m2, l1, lc1, lc2, inertia_1, inertia_2 = (p[name] for name in ("m1", "m2", "l1", "lc1", "lc2", "I1", "I2"))
    coupling = m2 * l1 * lc2
    mass = ca.vertcat(
        ca.horzcat(inertia_1 + inertia_2 + m1 * lc1**2 + m2 * (l1**2 + lc2**2) + 2 * coupling * ca.cos(q[1]),
                   inertia_2 + m2 * lc2**2 + coupling * ca.cos(q[1])),
        ca.horzcat(inertia_2 + m2 * lc2**2 + coupling * ca.cos(q[1]), inertia_2 + m2 * lc2**2),
    )
    coriolis = coupling * ca.sin(q[1]) * ca.vertcat(-dq[1] * (2 * dq[0] + dq[1]), dq[0] ** 2)
    forces = ca.vertcat(*(p[f"{muscle}_force"] for muscle in MUSCLES)) * u
    torque = ca.vertcat(p["shoulder_moment_arm"] * (forces[0] - forces[1]), p["elbow_moment_arm"] * (forces[2] - forces[3]))
    return ca.vertcat(dq, ca.solve(mass, torque - coriolis - p["damping"] * dq))


def write(folder: Path) -> Path:
    """Write the functions and ``model.yaml`` into ``folder``; returns the YAML's path."""
    folder.mkdir(parents=True, exist_ok=True)
    x, u, q = ca.SX.sym("x", 4), ca.SX.sym("u", len(MUSCLES)), ca.SX.sym("q", 2)
    p = {name: ca.SX.sym(name) for name in PARAMETERS}
    dynamics_inputs = [name for name in PARAMETERS if name not in ("l2",)]  # the hand's length does not move the arm
    ca.Function("dynamics", [x, u, *(p[name] for name in dynamics_inputs)], [dynamics(x, u, p)],
                ["x", "u", *dynamics_inputs], ["xdot"]).save(str(folder / "dynamics.casadi"))
    points = segment_points(q, p)
    ca.Function("hand_position", [q, p["l1"], p["l2"]], [points[:, -1]], ["q", "l1", "l2"], ["hand"]).save(str(folder / "hand_position.casadi"))
    ca.Function("segment_points", [q, p["l1"], p["l2"]], [points], ["q", "l1", "l2"], ["points"]).save(str(folder / "segment_points.casadi"))
    model = {
        "kind": "casadi",
        "description": "A planar 2-joint arm with 4 constant-moment-arm muscles, written by examples/models/write_two_joint_model.py.",
        "functions": {"dynamics": "dynamics.casadi", "hand_position": "hand_position.casadi", "segment_points": "segment_points.casadi"},
        "joints": {"names": ["shoulder", "elbow"], "lower_rad": [0.0, 0.0], "upper_rad": [3.14159, 3.14159]},
        "muscles": {"names": MUSCLES},
        "control": "activation",
        "parameters": PARAMETERS,
        "casadi_version": ca.__version__,
        "source": {"file": "examples/models/write_two_joint_model.py", "tool": f"casadi {ca.__version__}"},
    }
    path = folder / "model.yaml"
    path.write_text(yaml.safe_dump(model, sort_keys=False), encoding="utf-8")
    return path


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python examples/models/write_two_joint_model.py DIR")
    print(write(Path(sys.argv[1])))
