#!/usr/bin/env python3
"""Time from ``git clone`` to the demo's table, as a new user meets it (issue 23, item 1).

Clones the repository (HEAD of this checkout by default) into a temporary folder, runs
``python3 tasks.py demo`` there, and times the whole path until the command exits with the
table printed: the venv, the install, the first simulation. Each ``[tasks]`` line is
stamped, so the JSON says where the time went. The ahead-of-time build that the first demo
leaves running in the background is waited for (and timed) before the next round, so
rounds do not overlap. Prints JSON; quote the median.

    python3 scripts/first_result.py [--repeat 3] [--cold-cache] [--repo PATH]

``--cold-cache`` gives uv and pip empty caches, so every package is downloaded from the
registry as on a new machine; without it the machine's caches are used.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _one(repo: Path, cold: bool) -> dict[str, object]:
    with tempfile.TemporaryDirectory(prefix="puncture-rt-first-") as tmp:
        env = {k: v for k, v in os.environ.items() if not k.startswith(("PUNCTURE_RT_", "VIRTUAL_ENV"))}
        if cold:
            env["UV_CACHE_DIR"] = str(Path(tmp, "uv-cache"))
            env["PIP_NO_CACHE_DIR"] = "1"
        t0 = time.perf_counter()
        subprocess.run(["git", "clone", "-q", str(repo), str(Path(tmp, "clone"))], check=True)
        clone = Path(tmp, "clone")
        steps: list[dict[str, object]] = [{"t_s": round(time.perf_counter() - t0, 2), "step": "cloned"}]
        proc = subprocess.Popen([sys.executable, "tasks.py", "demo"], cwd=clone, env=env, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        assert proc.stdout is not None
        table = False
        tail: list[str] = []
        for line in proc.stdout:
            if line.startswith("[tasks]"):
                steps.append({"t_s": round(time.perf_counter() - t0, 2), "step": line[8:].strip()[:90]})
            table = table or line.lstrip().startswith("overall")
            tail = (tail + [line.rstrip()])[-4:]
        rc = proc.wait()
        total = time.perf_counter() - t0
        # the background build of the first demo: wait for it, so the next round starts quiet
        pid_file = clone / ".venv" / "aot-build.pid"
        build_s = None
        if pid_file.exists():
            pid = int(pid_file.read_text())
            while True:
                try:
                    os.kill(pid, 0)
                except OSError:
                    break
                time.sleep(0.5)
            build_s = round(time.perf_counter() - t0, 1)
        return {"seconds_to_table": round(total, 2), "exit": rc, "table_printed": table, "steps": steps,
                "background_build_done_s": build_s, "last_lines": tail}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cold-cache", action="store_true", help="empty uv/pip caches: every package downloaded")
    ap.add_argument("--repo", type=Path, default=REPO)
    a = ap.parse_args()
    runs = [_one(a.repo, a.cold_cache) for _ in range(max(1, a.repeat))]
    secs = [float(r["seconds_to_table"]) for r in runs]  # type: ignore[arg-type]
    out = {"median_s": round(statistics.median(secs), 2), "runs_s": secs, "target_s": 45.0,
           "met": all(r["table_printed"] and r["exit"] == 0 for r in runs) and statistics.median(secs) <= 45.0,
           "cold_cache": a.cold_cache, "load_avg": [round(x, 2) for x in os.getloadavg()],
           "commit": subprocess.run(["git", "-C", str(a.repo), "rev-parse", "--short", "HEAD"],
                                    capture_output=True, text=True).stdout.strip(), "runs": runs}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
