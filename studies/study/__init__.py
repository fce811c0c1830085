"""The paper's case study at scale on the lockstep harness (`handover study`; docs/study.md).

config.py (`StudyConfig`, the plan of trial jobs), trial.py (one trial on its own harness: the unit of
parallel work), engines.py (local processes, Ray), runner.py (`run_study`: run, store, JSON, report),
analysis.py (the numbers), report.py (Markdown and figures), cli.py (the command), service.py (the
control service's /studies endpoints).
"""
