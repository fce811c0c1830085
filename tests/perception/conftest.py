"""Perception tests render with MuJoCo headless: choose EGL before anything imports mujoco."""
import os

os.environ.setdefault("MUJOCO_GL", "egl")
