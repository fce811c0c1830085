"""What `python -m tools.docs` derives from the registry (shared/contract/registry.py) besides the
message reference: the key table of docs/messages.md, the key table of each service's README
(between the ``<!-- keys -->`` markers) and deploy/supervisord.conf.
"""
from __future__ import annotations

import re
from pathlib import Path

from shared.contract.registry import SERVICE_NAMES, SERVICES, STREAMS, Stream, prefix_of, reads, writes

ROOT = Path(__file__).resolve().parents[1]
BEGIN = "<!-- keys: generated from shared/contract/registry.py by `python -m tools.docs`; do not edit -->"
END = "<!-- /keys -->"


def _display_key(key: str) -> str:
    return re.sub(r"\{(\w+)\}", r"<\1>", key)


def _message(s: Stream, link_prefix: str) -> str:
    if s.message is None:
        return "-"
    name = f"[{s.message.__name__}]({link_prefix}#{s.message.__name__.lower()})"
    return f"{name} -> [Reply]({link_prefix}#reply)" if s.kind == "request" else name


def messages_key_table() -> list[str]:
    """The rows of docs/messages.md's key table: every stream of the registry."""
    out = ["| key (under `handover/<workcell>/`) | message | written by | read by | kind | rate |",
           "|---|---|---|---|---|---|"]
    for s in STREAMS:
        readers = ", ".join(f"`{r}`" if r in ("any", "cli") else r for r in s.readers) or "-"
        out.append(f"| `{_display_key(s.key)}` | {_message(s, '')} | {s.writer} | {readers} | {s.kind} | {s.rate or '-'} |")
    return out


def service_key_table(name: str) -> list[str]:
    """A service's own key table: what it writes (publishes, answers) and reads (subscribes, asks)."""
    link = "../../docs/messages.md"
    rows = []
    for s in writes(name):
        key = s.key.replace("{service}", name).replace("{prefix}", prefix_of(name))
        verb = {"request": "answers", "liveliness": "declares"}.get(s.kind, "writes")
        rows.append(f"| {verb} | `{_display_key(key)}` | {_message(s, link)} | {s.writes} |")
    for s in reads(name):
        verb = "asks" if s.kind == "request" else "reads"
        rows.append(f"| {verb} | `{_display_key(s.key)}` | {_message(s, link)} | {s.readers[name]} |")
    return [BEGIN, "", "| direction | key (under `handover/<workcell>/`) | message | use |", "|---|---|---|---|",
            *rows, "", END]


def readme_with_key_table(text: str, name: str) -> str:
    """``text`` (a service README) with its generated key table replaced (or added after the title)."""
    table = "\n".join(service_key_table(name))
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        return head + table + rest.split(END, 1)[1]
    title, _, body = text.partition("\n")
    return f"{title}\n\n## Keys\n\n{table}\n{body}"


_PROGRAM = """[program:{name}]
command=%(ENV_HANDOVER_PYTHON)s {command}
priority={priority}
directory=%(ENV_HANDOVER_ROOT)s
autorestart=true
startsecs={startsecs}
startretries=20
stopsignal=TERM
stopwaitsecs=5
stopasgroup=true
killasgroup=true
redirect_stderr=true
stdout_logfile=%(ENV_HANDOVER_RUN_DIR)s/logs/%(program_name)s.log
"""

_SUPERVISOR_HEAD = """; The handover stack under supervisord, generated from shared/contract/registry.py by
; `python -m tools.docs` (do not edit). Start it with `handover up`, which sets:
;   HANDOVER_ROOT     the repository root (working directory of every program)
;   HANDOVER_PYTHON   the Python interpreter of the project's virtual environment
;   HANDOVER_RUN_DIR  where the socket, pid file and logs go (settings: run_dir, default var/)
; Every HANDOVER_* variable in the environment of `handover up` reaches the services, so
; configuration overrides (HANDOVER_CONFIG=file.toml, HANDOVER_GRID__N=10, ...) apply to all of them.

[unix_http_server]
file=%(ENV_HANDOVER_RUN_DIR)s/supervisor.sock
chmod=0700

[supervisord]
logfile=%(ENV_HANDOVER_RUN_DIR)s/logs/supervisord.log
pidfile=%(ENV_HANDOVER_RUN_DIR)s/supervisord.pid
childlogdir=%(ENV_HANDOVER_RUN_DIR)s/logs
directory=%(ENV_HANDOVER_ROOT)s
nodaemon=false
silent=true

[rpcinterface:supervisor]
supervisor.rpcinterface_factory = supervisor.rpcinterface:make_main_rpcinterface

[supervisorctl]
serverurl=unix://%(ENV_HANDOVER_RUN_DIR)s/supervisor.sock
"""


def supervisord_conf() -> str:
    programs = [_PROGRAM.format(name=s.name, command=s.command, priority=s.priority,
                                startsecs=1 if s.name == "router" else 2) for s in SERVICES]
    return "\n".join([_SUPERVISOR_HEAD, *programs])


def generated_files() -> dict[Path, str]:
    """Every file derived from the registry, with the text it must hold (messages.md aside)."""
    out = {ROOT / "deploy" / "supervisord.conf": supervisord_conf()}
    for name in SERVICE_NAMES:
        path = ROOT / "services" / name / "README.md"
        out[path] = readme_with_key_table(path.read_text(), name)
    return out
