"""Scaling: per joint count (2, 4, 8) and per number of scenarios run at once (1, 2, 4).

Joints. The product is 8 joints throughout (the DBC carries 8, the plant is the dual arm),
so a run with fewer joints does not exist. What scales with n is measured apart:

* plant: the per-sub-step work of :meth:`host.plant.DualArmPlant.step` (mass matrix,
  inverse dynamics, (M + D_r) solve, torque command, PyBullet step, joint states)
  repeated here on the generated URDF cut to its first n joints (2: J1–J2 of the left arm,
  4: the left arm with its payload, 8: both arms). The 8-joint figure sits next to the
  real plant's floor (b) so the copy can be checked against it;
* law: ``Controller.step`` of the adaptive law built for n joints;
* DSP budget: ``dualarm-hil budget`` rows for n = 2, 4, 8 (see :mod:`bench.__main__`).

Scenarios. 1, 2 and 4 lock-step runs of the default scenario started together, each on
its own uvcan channel and in its own processes (host + target each): the real-time
factor of each and their sum (the machine's throughput).
"""

from __future__ import annotations

import time
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bench.floor import LAW_TICKS, SUBSTEPS, interleaved_us, law_inputs
from bench.lockstep import RUN_TIMEOUT_S, spec
from bench.report import median, ratio
from bench.runner import launch

JOINT_COUNTS = (2, 4, 8)
SCENARIO_COUNTS = (1, 2, 4)
SCENARIO_DURATION_S = 3.0
PLANT_PERIODS = 200


def cut_urdf(text: str, n_joints: int) -> str:
    """The robot's URDF with only joints j1..jn (and the links and payloads they carry)."""
    from dualarm_hil.host.urdf import joint_name

    root = ET.fromstring(text)
    keep_joints = {joint_name(j) for j in range(n_joints)}
    kept_links = {"torso"}
    for joint in list(root.iter("joint")):
        name = joint.get("name", "")
        parent = joint.find("parent")
        child = joint.find("child")
        if parent is None or child is None:
            continue
        parent_link, child_link = parent.get("link", ""), child.get("link", "")
        is_payload = joint.get("type") == "fixed"
        if name in keep_joints or (is_payload and parent_link in kept_links):
            kept_links.add(child_link)
        else:
            root.remove(joint)
    for link in list(root.iter("link")):
        if link.get("name") not in kept_links:
            root.remove(link)
    return ET.tostring(root, encoding="unicode")


class CutPlant:
    """The per-sub-step algorithm of DualArmPlant on an n-joint cut of the robot."""

    def __init__(self, n_joints: int, workdir: Path) -> None:
        from dualarm_hil.host.plant import reflected_inertia_kgm2
        from dualarm_hil.host.quiet_pybullet import pybullet as p
        from dualarm_hil.host.urdf import urdf_text
        from dualarm_hil.paper.parameters import GRAVITY_M_S2, neutral_pose_rad

        self.p = p
        self.n = n_joints
        path = workdir / f"cut-{n_joints}.urdf"
        path.write_text(cut_urdf(urdf_text(1.06, (4.0, 4.0)), n_joints))
        self.client = p.connect(p.DIRECT)
        p.setGravity(0, 0, -GRAVITY_M_S2, physicsClientId=self.client)
        self.body = p.loadURDF(str(path), useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE,
                               physicsClientId=self.client)
        self.joints = [i for i in range(p.getNumJoints(self.body, physicsClientId=self.client))
                       if p.getJointInfo(self.body, i, physicsClientId=self.client)[2]
                       != p.JOINT_FIXED]
        if len(self.joints) != n_joints:
            raise RuntimeError(f"cut URDF has {len(self.joints)} joints, expected {n_joints}")
        p.setTimeStep(1e-3 / SUBSTEPS, physicsClientId=self.client)
        p.setJointMotorControlArray(self.body, self.joints, p.VELOCITY_CONTROL,
                                    forces=[0.0] * n_joints, physicsClientId=self.client)
        self.reflected = reflected_inertia_kgm2()[:n_joints]
        self.rotor_matrix = np.diag(self.reflected)
        q0 = neutral_pose_rad()[:n_joints]
        for joint, q in zip(self.joints, q0, strict=True):
            p.resetJointState(self.body, joint, float(q), 0.0, physicsClientId=self.client)
        self.q = np.array(q0, dtype=float)
        self.qd = np.zeros(n_joints)
        zeros = [0.0] * n_joints
        self.zeros = zeros
        self.torque = np.array(p.calculateInverseDynamics(self.body, self.q.tolist(), zeros,
                                                          zeros, physicsClientId=self.client))

    def step(self) -> None:
        p, body, client = self.p, self.body, self.client
        q_list = self.q.tolist()
        mass = np.array(p.calculateMassMatrix(body, q_list, physicsClientId=client))
        bias = np.array(p.calculateInverseDynamics(body, q_list, self.qd.tolist(), self.zeros,
                                                   physicsClientId=client))
        qdd = np.linalg.solve(mass + self.rotor_matrix, self.torque - bias)
        applied = self.torque - self.reflected * qdd
        p.setJointMotorControlArray(body, self.joints, p.TORQUE_CONTROL,
                                    forces=applied.tolist(), physicsClientId=client)
        p.stepSimulation(physicsClientId=client)
        states = p.getJointStates(body, self.joints, physicsClientId=client)
        self.q = np.array([s[0] for s in states])
        self.qd = np.array([s[1] for s in states])

    def close(self) -> None:
        self.p.disconnect(physicsClientId=self.client)


def joints(workdir: Path) -> list[dict[str, Any]]:
    """Plant period and law tick per joint count (repetitions interleaved over n)."""
    from dualarm_hil.dsp_target.controller import make_controller

    workdir.mkdir(parents=True, exist_ok=True)
    plants = {n: CutPlant(n, workdir) for n in JOINT_COUNTS}
    functions: dict[str, tuple[Callable[[], object], int]] = {}
    try:
        for n, plant in plants.items():
            functions[f"plant{n}"] = (_period_of(plant), PLANT_PERIODS)
            functions[f"law{n}"] = (_ticks_of(make_controller("adaptive", n_joints=n,
                                                              period_s=1e-3), n), LAW_TICKS)
        for function, _ in functions.values():
            for _ in range(20):
                function()
        us = interleaved_us(functions)
    finally:
        for plant in plants.values():
            plant.close()
    return [{"joints": n, "plant_period_us": us[f"plant{n}"], "law_tick_us": us[f"law{n}"],
             "note": "plant-only and law-only (the product runs 8 joints)"}
            for n in JOINT_COUNTS]


def _period_of(plant: CutPlant) -> Callable[[], None]:
    def period() -> None:
        for _ in range(SUBSTEPS):
            plant.step()
    return period


def _ticks_of(controller: Any, n_joints: int) -> Callable[[], None]:
    inputs = law_inputs(LAW_TICKS, n_joints)
    position = [0]

    def tick() -> None:
        k = position[0]
        controller.step(*inputs[k])
        position[0] = (k + 1) % LAW_TICKS
    return tick


def scenarios(workdir: Path, counts: tuple[int, ...] = SCENARIO_COUNTS,
              duration_s: float = SCENARIO_DURATION_S) -> list[dict[str, Any]]:
    """RTF of 1, 2, 4 lock-step runs at once."""
    rows = []
    for count in counts:
        launched = [launch(spec(f"sc{count}-{i}", duration_s), workdir / f"sc{count}-{i}")
                    for i in range(count)]
        figures = [run.wait(RUN_TIMEOUT_S) for run in launched]
        ticks = [f["tick_us_mean"] for f in figures]
        rtf = [ratio(1e3, t) for t in ticks]
        rows.append({"scenarios": count, "duration_s": duration_s,
                     "tick_us_per_run": [round(t, 1) for t in ticks],
                     "tick_us_median": median(ticks),
                     "rtf_each_median": median(rtf), "rtf_aggregate": sum(rtf),
                     "exit_codes": [f["exit_code"] for f in figures]})
    return rows


def run(workdir: Path, scenario_counts: tuple[int, ...] = SCENARIO_COUNTS,
        duration_s: float = SCENARIO_DURATION_S) -> dict[str, Any]:
    """The scaling part of the benchmark."""
    started = time.perf_counter()
    result: dict[str, Any] = {"joints": joints(workdir / "joints"),
              "scenarios": scenarios(workdir, scenario_counts, duration_s)}
    result["elapsed_s"] = round(time.perf_counter() - started, 1)
    return result
