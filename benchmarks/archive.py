"""Keep benchmark runs in the repository, and put them back to resume or add up.

Run: ``.venv/bin/python benchmarks/archive.py save RUN DEST`` and
``.venv/bin/python benchmarks/archive.py restore DEST RUN``.

The 50-episode tables of issues #5 and #7 take tens of core-hours on a two-core machine: more
than one session, whose ``runs/`` folder is gone at the next. ``save`` copies every run found
under ``RUN`` (a folder holding ``config.toml``: one ``adaptarm run --out``, or the per-fault
or per-scenario folders of ``benchmarks/faults.py`` and ``benchmarks/autonomy.py``) to
``DEST`` with what a resume and the tables need: ``config.toml``, ``scenario.toml``,
``metrics.json``, ``episodes.jsonl`` without each episode's list of MPC solve times (nine
tenths of its size; the timings are measured by ``benchmarks/controller.py``), and
``events.jsonl`` gzipped. ``restore`` writes them back as a run folder, so that the same
benchmark command with ``--resume`` plays only the episodes still missing and prints the
table over all of them. ``mpc_solve_ms`` in the resumed metrics then covers the new episodes
only.
"""

from __future__ import annotations

import argparse
import gzip
import json
import shutil
import sys
from pathlib import Path

#: Files copied as they are.
PLAIN = ("config.toml", "scenario.toml", "metrics.json")
#: Per-episode fields left out of the archive (large, and not needed to resume or to grade).
DROPPED = ("solve_times",)


def runs_under(root: Path, what: str = "run folder") -> list[Path]:
    """Every run folder (one holding ``config.toml``) at or under ``root``, sorted.

    Raises:
        FileNotFoundError: There is none (the message says ``what`` was looked for).
    """
    runs = sorted(p.parent for p in root.rglob("config.toml"))
    if not runs:
        raise FileNotFoundError(f"no {what} (with config.toml) under {root}")
    return runs


def save(run_root: Path, dest: Path) -> list[Path]:
    """Archive every run under ``run_root`` into ``dest`` (same relative layout).

    Returns:
        The archived folders.

    Raises:
        FileNotFoundError: No run folder under ``run_root``.
    """
    runs = runs_under(run_root)
    out = []
    for run in runs:
        target = dest / run.relative_to(run_root)
        target.mkdir(parents=True, exist_ok=True)
        for name in PLAIN:
            if (run / name).is_file():
                shutil.copyfile(run / name, target / name)
        episodes = run / "episodes.jsonl"
        if episodes.is_file():
            with episodes.open() as src, (target / "episodes.jsonl").open("w") as dst:
                for line in src:
                    if not line.strip():
                        continue
                    try:
                        record = json.loads(line)
                    except json.JSONDecodeError:
                        continue  # a line cut by a kill: the resume plays that episode again
                    for key in DROPPED:
                        record.pop(key, None)
                    dst.write(json.dumps(record) + "\n")
        events = run / "events.jsonl"
        if events.is_file():
            with events.open("rb") as src, gzip.open(target / "events.jsonl.gz", "wb") as gz:
                shutil.copyfileobj(src, gz)
        out.append(target)
    return out


def restore(archive_root: Path, run_root: Path) -> list[Path]:
    """Write the runs archived under ``archive_root`` back as run folders under ``run_root``.

    Returns:
        The restored run folders.

    Raises:
        FileNotFoundError: No archived run under ``archive_root``.
        FileExistsError: A run folder to restore already holds episodes (nothing is merged
            into, or overwritten in, a live run).
    """
    runs = runs_under(archive_root, "archived run")
    out = []
    for arch in runs:
        target = run_root / arch.relative_to(archive_root)
        if (target / "episodes.jsonl").is_file():
            raise FileExistsError(f"{target} already holds episodes.jsonl; not overwritten")
        target.mkdir(parents=True, exist_ok=True)
        for name in (*PLAIN, "episodes.jsonl"):
            if (arch / name).is_file():
                shutil.copyfile(arch / name, target / name)
        gz = arch / "events.jsonl.gz"
        if gz.is_file():
            with gzip.open(gz, "rb") as src, (target / "events.jsonl").open("wb") as dst:
                shutil.copyfileobj(src, dst)
        out.append(target)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_save = sub.add_parser("save", help="archive the runs under RUN into DEST")
    p_save.add_argument("run", type=Path)
    p_save.add_argument("dest", type=Path)
    p_restore = sub.add_parser("restore", help="write the runs archived in DEST back under RUN")
    p_restore.add_argument("dest", type=Path)
    p_restore.add_argument("run", type=Path)
    args = parser.parse_args(argv)
    try:
        done = save(args.run, args.dest) if args.command == "save" else restore(args.dest, args.run)
    except (FileNotFoundError, FileExistsError) as err:
        print(f"archive: {err}", file=sys.stderr)
        return 2
    for path in done:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
