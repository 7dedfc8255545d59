"""MJX itself: imported quietly, and the imagination's MjModel put on the accelerator."""

from __future__ import annotations

import contextlib
import io

import mujoco

from mjx_imagine.config import MJX_SOLVER


def import_mjx():
    """mujoco.mjx without the "Failed to import warp" lines it prints when warp-lang is absent."""
    with contextlib.redirect_stdout(io.StringIO()):
        from mujoco import mjx
    return mjx


def is_warp(x) -> bool:
    """Whether an mjx.Model or mjx.Data is on MJX's Warp implementation (MuJoCo Warp)."""
    return getattr(getattr(x, "impl", None), "value", None) == "warp"


def put_model(model: mujoco.MjModel):
    """The imagination on the accelerator: mjx.Model (float32 unless jax_enable_x64), with MJX's own
    solver effort if the model names one (Physics.mjx_solver)."""
    mx = import_mjx().put_model(model, impl="jax")
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, MJX_SOLVER)
    if i >= 0:
        it, ls = (int(v) for v in model.numeric_data[model.numeric_adr[i]:][:2])
        mx = mx.replace(opt=mx.opt.replace(iterations=it, ls_iterations=ls))
    return mx
