"""Run every benchmark in turn: `python -m bench` (each one is also `python -m bench.<name>`)."""
import pkgutil
import subprocess
import sys
from pathlib import Path

SKIP = {"common", "__main__"}

if __name__ == "__main__":
    names = sorted(m.name for m in pkgutil.iter_modules([str(Path(__file__).parent)]) if m.name not in SKIP)
    failed = []
    for name in names:
        print(f"\n=== bench.{name} ===", flush=True)
        if subprocess.run([sys.executable, "-m", f"bench.{name}"]).returncode != 0:
            failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}")
        sys.exit(1)
