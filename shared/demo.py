"""The main job (`handover demo`, `make demo`): start the stack, show it healthy, stop it.

It grows into the full demo (a preemptive and a reactive trial over HTTP) as the services land.
"""
from __future__ import annotations

from shared.stack import Stack


def run_demo(stack: Stack) -> int:
    from shared.cli import _print_health

    print("starting the stack under supervisord ...")
    stack.up()
    try:
        health = stack.wait_healthy()
        _print_health(health)
        placeholders = [n for n, h in health.items() if h["placeholder"]]
        if placeholders:
            print(f"placeholders (not implemented yet): {', '.join(placeholders)}")
        return 0
    finally:
        stack.down()
        print("stack stopped")
