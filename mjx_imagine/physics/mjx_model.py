"""MJX itself: imported quietly, and the imagination's MjModel put on the accelerator."""

from __future__ import annotations

import contextlib
import io

import mujoco

from mjx_imagine.config import Physics


def import_mjx():
    """mujoco.mjx without the "Failed to import warp" lines it prints when warp-lang is absent."""
    with contextlib.redirect_stdout(io.StringIO()):
        from mujoco import mjx
    return mjx


def is_warp(x) -> bool:
    """Whether an mjx.Model or mjx.Data is on MJX's Warp implementation (MuJoCo Warp)."""
    return getattr(getattr(x, "impl", None), "value", None) == "warp"


def put_model(model: mujoco.MjModel, physics: Physics | None = None):
    """The imagination on the accelerator: mjx.Model (float32 unless jax_enable_x64), with MJX's own
    solver effort where `physics` names one (Physics.mjx_solver)."""
    mx = import_mjx().put_model(model, impl="jax")
    if physics is not None and physics.mjx_solver:
        it, ls = physics.mjx_solver
        mx = mx.replace(opt=mx.opt.replace(iterations=it, ls_iterations=ls))
    return mx
