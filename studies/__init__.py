"""Offline studies on the in-process cores: the lockstep harness, the in-process workcell, the intent tools.

Nothing here runs as a service: `studies.lockstep` steps the simulator, perception, intent and planner
cores together on sim time; `studies.workcell` drives the control service's `TrialRunner` through it;
`studies.intent` records datasets, trains and evaluates the intent model.
"""
