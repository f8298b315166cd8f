"""How far off each simulated device is from the scene's truth, per gesture and level, over seeds.

Usage::

    PYTHONPATH=$PWD python benchmarks/device_accuracy.py [--seeds 101,102,103]
        [--rigs velocity,area,depth] [--work DIR] [--jobs N] [--json OUT.json]

For every seed and rig (``benchmarks/rigs/acc-{velocity,area,depth}.yaml``: the devices and
comparisons of ``rigs/sim-*.yaml`` with one short trial per gesture and level) it writes the
rig with the seed in the scene and in every emulator's URL (so the instruments' noise is drawn
anew too), then runs ``touchrig simulate`` (virtual time, fixed start), ``touchrig contact`` and
``touchrig report --json``, and reads ``metrics.json``. Per device and attribute against the
truth (EM tracker velocity, mat area, laser depth; the camera's velocity, area and depth in
every rig), gesture and level it prints the frames compared (n, summed over seeds) and the MAE
and bias as mean +- standard deviation across seeds, as markdown tables. Existing sessions and
reports in ``--work`` are reused (delete the folder to run again from scratch).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parent.parent
RIGS = {name: REPO / "benchmarks" / "rigs" / f"acc-{name}.yaml"
        for name in ("velocity", "area", "depth")}
TOUCHRIG = [sys.executable, "-m", "acquire.cli"]
START = "2026-01-01T00:00:00Z"
DEFAULT_SEEDS = (101, 102, 103)

# (comparison name, attribute) -> (device, attribute label, units); every one against the truth
ROWS: dict[tuple[str, str], tuple[str, str, str]] = {
    ("em-velocity", "velocity_abs_mm_s"): ("EM tracker", "velocity, absolute", "mm/s"),
    ("mat-area", "area_mm2"): ("pressure mat", "area", "mm²"),
    ("laser-depth", "depth_mm"): ("laser", "depth", "mm"),
    ("kinect-velocity-truth", "velocity_abs_mm_s"): ("camera", "velocity, absolute", "mm/s"),
    ("kinect-area-truth", "area_mm2"): ("camera", "area", "mm²"),
    ("kinect-depth-truth", "depth_mm"): ("camera", "depth", "mm"),
}

log = logging.getLogger("device_accuracy")


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def seeded_rig(rig: Path, seed: int, out: Path) -> Path:
    """The rig with ``seed`` in ``scene.seed`` and every ``seed=N`` URL option."""
    text = re.sub(r"seed=\d+", f"seed={seed}", rig.read_text())
    text = re.sub(r"scene: \{seed: \d+", f"scene: {{seed: {seed}", text)
    path = out / f"{rig.stem}-{seed}.yaml"
    path.write_text(text)
    return path


def _run(args: list[str]) -> str:
    p = subprocess.run([*TOUCHRIG, *args], cwd=REPO, env=_env(), capture_output=True,
                       text=True, check=False)
    if p.returncode != 0:
        raise RuntimeError(f"touchrig {' '.join(args)} exited {p.returncode}:\n{p.stderr[-2000:]}")
    return p.stdout


def one(rig_name: str, seed: int, work: Path) -> tuple[str, int, dict[str, Any], dict[str, float]]:
    """Simulate, contact and report one rig at one seed; its metrics and wall seconds per step."""
    d = work / f"{rig_name}-{seed}"
    d.mkdir(parents=True, exist_ok=True)
    metrics = d / "report" / "metrics.json"
    wall: dict[str, float] = {}
    if not metrics.exists():
        rig = seeded_rig(RIGS[rig_name], seed, d)
        t0 = time.perf_counter()
        session = Path(_run(["simulate", str(rig), "--out", str(d), "--seed", str(seed),
                             "--start", START]).strip().splitlines()[-1])
        wall["simulate"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        _run(["contact", str(session)])
        wall["contact"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        _run(["report", str(session), "--out", str(d / "report"), "--json"])
        wall["report"] = time.perf_counter() - t0
        log.info("%s seed %d: %s", rig_name, seed,
                 ", ".join(f"{k} {v:.0f} s" for k, v in wall.items()))
    return rig_name, seed, json.loads(metrics.read_text()), wall


def collect(results: list[tuple[str, int, dict[str, Any], dict[str, float]]]
            ) -> dict[tuple[str, str, str, str, str], dict[int, dict[str, float]]]:
    """(device, attribute, rig, gesture, level) -> seed -> {n, mae, bias}."""
    out: dict[tuple[str, str, str, str, str], dict[int, dict[str, float]]] = defaultdict(dict)
    for rig_name, seed, metrics, _ in results:
        for c in metrics["comparisons"]:
            row = ROWS.get((c["name"], c["attribute"]))
            if row is None or c["status"] != "ok":
                continue
            for g in c["per_group"]:
                if not g.get("n"):
                    continue
                key = (row[0], row[1], rig_name, g["gesture"], g.get("level") or "-")
                out[key][seed] = {"n": g["n"], "mae": g["mae"], "bias": g["bias"]}
    return out


def _ms(values: list[float], digits: int) -> str:
    a = np.asarray(values, dtype=float)
    sd = f" ± {np.std(a, ddof=1):.{digits}f}" if len(a) > 1 else ""
    return f"{np.mean(a):+.{digits}f}{sd}"


def table(data: dict[tuple[str, str, str, str, str], dict[int, dict[str, float]]],
          seeds: list[int]) -> str:
    """Markdown: one table per device and attribute, a row per rig, gesture and level."""
    units = {(d, a): u for d, a, u in ROWS.values()}
    lines: list[str] = []
    for dev, attr in dict.fromkeys((k[0], k[1]) for k in sorted(data)):
        u = units[(dev, attr)]
        digits = 0 if u == "mm²" else 1 if u == "mm/s" else 2
        lines += [f"**{dev}: {attr} ({u})**", "",
                  "| rig | gesture/level | seeds | n | MAE, mean ± sd over seeds | "
                  "bias, mean ± sd over seeds |", "|---|---|---:|---:|---:|---:|"]
        for key in sorted(k for k in data if k[:2] == (dev, attr)):
            per = [data[key][s] for s in seeds if s in data[key]]
            mae = _ms([p["mae"] for p in per], digits).lstrip("+")
            bias = _ms([p["bias"] for p in per], digits)
            n = int(sum(p["n"] for p in per))
            lines.append(f"| {key[2]} | {key[3]}/{key[4]} | {len(per)} | {n} | {mae} | {bias} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run every rig at every seed and print the accuracy tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default=",".join(map(str, DEFAULT_SEEDS)))
    ap.add_argument("--rigs", default=",".join(RIGS))
    ap.add_argument("--work", type=Path, help="where sessions and reports go (default: a "
                    "temporary folder, removed afterwards)")
    ap.add_argument("--jobs", type=int, default=1, help="rigs run at once (each is one process)")
    ap.add_argument("--json", type=Path, help="also write the aggregated figures here")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    seeds = [int(s) for s in args.seeds.split(",")]
    rigs = args.rigs.split(",")
    tmp = None if args.work else tempfile.TemporaryDirectory(prefix="device_accuracy-")
    work: Path = args.work if tmp is None else Path(tmp.name)
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        results = list(pool.map(lambda rs: one(rs[0], rs[1], work),
                                [(r, s) for s in seeds for r in rigs]))
    total = time.perf_counter() - t0
    data = collect(results)
    print(f"Seeds {', '.join(map(str, seeds))}; rigs {', '.join(rigs)}; "
          f"{total:.0f} s of wall time.\n")
    print(table(data, seeds))
    if args.json:
        args.json.write_text(json.dumps(
            {"seeds": seeds, "rigs": rigs, "wall_s": total,
             "steps_wall_s": {f"{r}-{s}": w for r, s, _, w in results},
             "rows": [{"device": k[0], "attribute": k[1], "rig": k[2], "gesture": k[3],
                       "level": k[4], "per_seed": v} for k, v in sorted(data.items())]},
            indent=1))
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
