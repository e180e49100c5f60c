"""``SimConfig``: physics, grasp and termination settings of :class:`vihope_env.sim.InHandSim`."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from vihope_env.hand.hand_mjcf import HandConfig

__all__ = ["SimConfig"]


_INTEGRATORS = {"euler": mujoco.mjtIntegrator.mjINT_EULER, "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
                "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT, "rk4": mujoco.mjtIntegrator.mjINT_RK4}
_SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG, "pgs": mujoco.mjtSolver.mjSOL_PGS}
_CONES = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}


def _check(name: str, value: Any, lo: float, hi: float, integer: bool = False) -> None:
    ok = isinstance(value, (int, np.integer)) if integer else isinstance(value, (int, float, np.number))
    if isinstance(value, bool) or not ok or not math.isfinite(value) or not lo <= value <= hi:
        raise ValueError(f"SimConfig.{name} must be {'an integer' if integer else 'a number'} in [{lo}, {hi}], "
                         f"got {value!r}")


@dataclass(frozen=True)
class SimConfig:
    """Physics, grasp and termination settings (defaults measured in the module's benchmark).

    Attributes:
        timestep: MuJoCo timestep (s); n_substeps: ``mj_step`` calls per control step
            (control dt = timestep x n_substeps = 48 ms by default).
        integrator: "implicitfast", "implicit", "euler" or "rk4".
        solver: "newton", "cg" or "pgs"; iterations, ls_iterations: its iteration limits.
        cone: "pyramidal" or "elliptic"; impratio: frictional-to-normal impedance ratio (> 1 makes
            friction stiffer: a squeezed object does not creep out of the grasp).
        noslip_iterations: extra no-slip iterations (0 = off; about doubles the step cost).
        multiccd: several contacts per convex pair (flat faces rest stably; MuJoCo's default).
        finger_kp (N m/rad), finger_force_limit (N m), finger_damping (N m s/rad),
        finger_armature (kg m^2): the finger position servos and joints.
        friction: sliding friction of hand and object; condim: contact dimensionality of the hand.
        object_gravcomp: fraction of the object's weight compensated (0 = real gravity).
        drop_distance: dropped when the object's centre moves farther (m), in the palm frame, from
            where the palm held it at the start of the episode.
        close_time, settle_time: reset phases (s): fingers closing with the object weightless, then
            holding it under gravity before the episode starts.
        squeeze: how far (rad) past the contact configuration the flexion targets are set.
        position_noise: in-hand offset (m) along the palm's y and of the object's top along z.
        rotation_noise_deg: in-hand tilt (deg) about each palm axis.
        max_speed: any |qvel| entry above this (m/s or rad/s) counts as unstable.
    """

    timestep: float = 0.008
    n_substeps: int = 6
    integrator: str = "implicitfast"
    solver: str = "newton"
    iterations: int = 20
    ls_iterations: int = 8
    cone: str = "pyramidal"
    impratio: float = 10.0
    noslip_iterations: int = 0
    multiccd: bool = True
    finger_kp: float = 3.0
    finger_force_limit: float = 0.9
    finger_damping: float = 0.1
    finger_armature: float = 0.002
    friction: float = 1.0
    condim: int = 3
    object_gravcomp: float = 0.0
    drop_distance: float = 0.1
    close_time: float = 0.4
    settle_time: float = 0.3
    squeeze: float = 0.25
    position_noise: float = 0.008
    rotation_noise_deg: float = 15.0
    max_speed: float = 50.0

    def __post_init__(self) -> None:
        _check("timestep", self.timestep, 1e-4, 0.02)
        _check("n_substeps", self.n_substeps, 1, 1000, integer=True)
        for name, choices in (("integrator", _INTEGRATORS), ("solver", _SOLVERS), ("cone", _CONES)):
            if getattr(self, name) not in choices:
                raise ValueError(f"SimConfig.{name} must be one of {tuple(choices)}, got {getattr(self, name)!r}")
        _check("iterations", self.iterations, 1, 1000, integer=True)
        _check("ls_iterations", self.ls_iterations, 1, 1000, integer=True)
        _check("impratio", self.impratio, 1.0, 100.0)
        _check("noslip_iterations", self.noslip_iterations, 0, 1000, integer=True)
        _check("object_gravcomp", self.object_gravcomp, 0.0, 1.0)
        _check("drop_distance", self.drop_distance, 0.01, 1.0)
        _check("close_time", self.close_time, 0.01, 5.0)
        _check("settle_time", self.settle_time, 0.0, 5.0)
        _check("squeeze", self.squeeze, 0.0, 1.5)
        _check("position_noise", self.position_noise, 0.0, 0.05)
        _check("rotation_noise_deg", self.rotation_noise_deg, 0.0, 90.0)
        _check("max_speed", self.max_speed, 1.0, 1e4)
        if not isinstance(self.multiccd, bool):
            raise ValueError(f"SimConfig.multiccd must be a bool, got {self.multiccd!r}")
        self.hand_config()  # gains, force limit, damping, armature, friction, condim

    @property
    def control_dt(self) -> float:
        """Simulated seconds per control step."""
        return self.timestep * self.n_substeps

    def hand_config(self) -> HandConfig:
        """The hand parameters this config implies (raises ValueError naming the SimConfig field)."""
        try:
            return HandConfig(finger_kp=self.finger_kp, finger_force_limit=self.finger_force_limit,
                              finger_damping=self.finger_damping, finger_armature=self.finger_armature,
                              friction=self.friction, condim=self.condim)
        except ValueError as err:
            raise ValueError(str(err).replace("HandConfig.", "SimConfig.")) from None

    def apply_options(self, opt: mujoco.MjOption) -> None:
        """Write the solver settings into ``model.opt``."""
        opt.timestep, opt.integrator = self.timestep, _INTEGRATORS[self.integrator]
        opt.solver, opt.cone = _SOLVERS[self.solver], _CONES[self.cone]
        opt.iterations, opt.ls_iterations = self.iterations, self.ls_iterations
        opt.impratio, opt.noslip_iterations = self.impratio, self.noslip_iterations
        flag = int(mujoco.mjtDisableBit.mjDSBL_MULTICCD)
        opt.disableflags = (opt.disableflags & ~flag) | (0 if self.multiccd else flag)
