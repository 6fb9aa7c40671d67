"""Behaviour snapshot: every shipped pipeline's BOP results on fixed synthetic sets, for before/after checks.

    python scripts/pipeline_snapshot.py snapshot --out /tmp/snap-before
    ... change the code ...
    python scripts/pipeline_snapshot.py snapshot --out /tmp/snap-after
    python scripts/pipeline_snapshot.py compare /tmp/snap-before /tmp/snap-after

The sets are the demo's (retail-fallen, 1 scene x 4 frames, seed 0) and a brake-plates set (1 scene x 4 frames,
seed 0). ``compare`` reports every results CSV whose rows differ in anything but the ``time`` column and exits 1
when one does.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATASETS = {"retailfallen": ("retail-fallen", 4), "brakeplates": ("brake-plates", 4)}


def snapshot(out: Path) -> None:
    from rich.progress import track

    from posekit.datasets.synth import generate
    from posekit.harness.run import run_pipeline_on_dataset

    pipelines = sorted((ROOT / "pipelines").glob("*.yaml"))
    for folder, (scenario, frames) in DATASETS.items():
        data = out / "data" / folder
        if not data.exists():
            generate(scenario, data, scenes=1, frames=frames, seed=0)
        for path in track(pipelines, description=f"{scenario}: {len(pipelines)} pipelines"):
            run_pipeline_on_dataset(path, dataset_root=data, out_dir=out / "runs" / folder / path.stem)


def _rows_without_time(path: Path) -> list[tuple[str, ...]]:
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    return [tuple(v for k, v in row.items() if k != "time") for row in rows]


def compare(before: Path, after: Path) -> int:
    names = sorted(p.relative_to(before) for p in (before / "runs").rglob("*.csv"))
    if not names:
        print(f"no results CSVs under {before / 'runs'}", file=sys.stderr)
        return 2
    differ = []
    for name in names:
        other = after / name
        if not other.exists() or _rows_without_time(before / name) != _rows_without_time(other):
            differ.append(str(name))
    extra = sorted(
        str(p.relative_to(after))
        for p in (after / "runs").rglob("*.csv")
        if not (before / p.relative_to(after)).exists()
    )
    for name in differ:
        print(f"differs: {name}")
    for name in extra:
        print(f"only in {after}: {name}")
    print(f"{len(names) - len(differ)} of {len(names)} results CSVs identical apart from the time column")
    return 1 if differ or extra else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    snap = sub.add_parser("snapshot", help="run every shipped pipeline on the fixed sets")
    snap.add_argument("--out", type=Path, required=True)
    cmp_ = sub.add_parser("compare", help="compare two snapshots, ignoring the time column")
    cmp_.add_argument("before", type=Path)
    cmp_.add_argument("after", type=Path)
    args = parser.parse_args()
    if args.command == "snapshot":
        snapshot(args.out)
        return 0
    return compare(args.before, args.after)


if __name__ == "__main__":
    sys.exit(main())
