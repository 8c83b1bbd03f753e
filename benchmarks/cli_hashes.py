"""Hash the output of ``trajopt`` command lines, to check that a refactor of the command
leaves what it prints unchanged (issue 29, deliverable 5: the thin front).

Each command runs as ``python -m trajopt ...`` in a child process (a fresh temporary folder
for its ``--out``/``--record`` paths); its exit code, its stdout and the lines of its
stderr that are not progress reports are kept, with the wall-clock figures masked: the
``*_wall_s`` and ``sim_real_time_factor`` fields (JSON and text) and the ``wall`` column of
a comparison table, and the tree's and the temporary folder's paths. Run it on two trees
and compare:

``PYTHONPATH=/old/tree python benchmarks/cli_hashes.py --out before.json``
``PYTHONPATH=$PWD python benchmarks/cli_hashes.py --out after.json --compare before.json``

Writes nothing into docs/ (a checking tool, not a figure). ``--quick`` leaves out the
two slowest commands (the 100-vehicle comparison and the MuJoCo flights).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

import trajopt

#: The tree under test (the paths it prints are masked, so that two trees compare).
ROOT = str(Path(trajopt.__file__).resolve().parents[1])
#: The command lines (after ``trajopt``); ``{tmp}`` is the run's temporary folder.
COMMANDS = [
    "check head_on_2", "check soccer_play_off", "check crowd_antipodal_2d_100",
    "check att_4_5_1_rendezvous", "check head_on_2 --set relax.phi_deg=wide",
    "check head_on_2 --set nope.x=1", "check head_on_2 --set bad",
    "check head_on_2 --set nlp.nope=1",
    "solve head_on_2 --json", "solve head_on_2", "solve head_on_2 --method nope",
    "solve head_on_2 --method ' '", "solve head_on_2 --method nlp --set relax.phi_deg=100",
    "solve head_on_2 --set relax.phi_deg=wide", "solve head_on_2 --set relax.nope=1",
    "solve soccer_play_off --json", "solve att_4_5_1_rendezvous --json",
    "solve head_on_2 --out {tmp}/s --json", "solve head_on_2 --out /dev/null",
    "compare head_on_2 --json", "compare head_on_2", "compare head_on_2 --methods relax,nope",
    "compare head_on_2 --methods relax,relax", "compare head_on_2 --methods ,",
    "compare head_on_2 --set relax.phi_deg=wide", "compare att_4_5_1_rendezvous --json",
    "compare head_on_2 --out {tmp}/c --json",
    "track head_on_2 --json", "track head_on_2 --seed -5", "track head_on_2 --sim bogus",
    "track head_on_2 --method relax", "track track_a61_waypoints --json",
    "track track_a62_two_drone", "track att_4_5_1_rendezvous",
    "track att_4_5_1_rendezvous --sim mujoco --seed 3",
    "track att_4_5_1_rendezvous --sim mujoco --method nope", "track sphere_formation_4",
    "track head_on_2 --out {tmp}/t --record {tmp}/t.rrd --json",
]
#: The slow ones (left out by ``--quick``).
SLOW = ["compare crowd_antipodal_2d_100 --json --methods crowd,nlp,consensus",
        "track att_4_5_1_rendezvous --sim mujoco --json", "track head_on_2 --sim mujoco --json"]
#: Wall-clock budget of one command, seconds.
TIMEOUT_S = 600
#: Summary fields that measure wall-clock time (masked).
WALL = re.compile(r'("?(?:solve_wall_s|plan_wall_s|sim_wall_s|sim_real_time_factor)"?[ :]+)'
                  r'[-+0-9.e]+')
#: stderr lines that report progress (timed, so dropped).
PROGRESS = re.compile(r"^\S+ \S+.*: (\d+(\.\d+)? s|finished in)|\r")


def _masked_table(text: str) -> str:
    """``text`` with the ``wall`` column of a comparison table (its third) masked."""
    out, in_table = [], False
    for line in text.splitlines():
        if re.fullmatch(r"-+(  -+)+", line):
            in_table = True
        elif in_table and line.strip() and not line.startswith(("(", "declined")):
            cells = line.replace(" (baseline)", "_(baseline)").split()
            if len(cells) > 2:
                line = " ".join(cells[:2] + ["X"] + cells[3:])
        else:
            in_table = False
        out.append(line)
    return "\n".join(out)


def run(command: str, tmp: str) -> dict[str, object]:
    """One command's exit code and the hashes of its masked stdout and stderr."""
    argv = [sys.executable, "-m", "trajopt", *shlex.split(command.format(tmp=tmp))]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=TIMEOUT_S,
                       env={**os.environ, "NO_COLOR": "1"})
    out = _masked_table(WALL.sub(r"\1X", p.stdout)).replace(tmp, "{tmp}").replace(ROOT, "{root}")
    err = "\n".join(line for line in p.stderr.splitlines() if not PROGRESS.search(line))
    err = err.replace(tmp, "{tmp}").replace(ROOT, "{root}")
    return {"rc": p.returncode, "stdout": hashlib.sha256(out.encode()).hexdigest()[:16],
            "stderr": hashlib.sha256(err.encode()).hexdigest()[:16], "error": err[-300:]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="JSON file to write the hashes to")
    ap.add_argument("--compare", help="hashes of another tree: print the differences")
    ap.add_argument("--quick", action="store_true", help="leave out the slow commands")
    args = ap.parse_args()
    rows = {}
    for command in COMMANDS + ([] if args.quick else SLOW):
        with tempfile.TemporaryDirectory() as tmp:
            rows[command] = run(command, tmp)
        print(f"{rows[command]['rc']:>3}  {command}", flush=True)
    Path(args.out).write_text(json.dumps(rows, indent=1))
    if not args.compare:
        return 0
    before = json.loads(Path(args.compare).read_text())
    differ = [c for c in rows if c in before and {k: rows[c][k] for k in ("rc", "stdout",
              "stderr")} != {k: before[c][k] for k in ("rc", "stdout", "stderr")}]
    for c in differ:
        print(f"differs: {c}\n  before: {before[c]}\n  after:  {rows[c]}")
    print(f"{len(rows) - len(differ)} of {len(rows)} commands print the same")
    return 1 if differ else 0


if __name__ == "__main__":
    raise SystemExit(main())
