"""Batch conversion at scale: 60 traces, 5 of them malformed, converted by ``nrp batch`` and
then converted again (the resumed rerun must repeat nothing).

Run: .venv/bin/python bench/batch.py [--workers 2] [--scene lab] [--keep DIR] [--simulate]

The 55 valid traces are the 30 demonstrations of examples/demos and 25 of them again under
other names; the 5 malformed ones are corrupted copies (truncated JSON, an unknown state
role filler, a type the knowledge base does not know, a wrong format tag, a missing
required key). Prints both runs' wall time and counts, checks 55 programs and 5 error
entries, and that the rerun converted nothing and left every result file untouched.
"""

from __future__ import annotations

import argparse
import copy
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEMOS = ROOT / "examples" / "demos"


def make_traces(folder: Path) -> None:
    demos = sorted(DEMOS.glob("*.json"))
    for path in demos:
        shutil.copy(path, folder / path.name)
    for path in demos[:25]:
        shutil.copy(path, folder / f"{path.stem}_again.json")
    data = json.loads(demos[0].read_text())
    (folder / "bad_1_truncated.json").write_text(json.dumps(data)[: len(json.dumps(data)) // 2])
    bad = copy.deepcopy(data)
    i = next(i for i, s in enumerate(bad["states"]) if "supporter" in s)
    bad["states"][i]["supporter"] = "Shelf_9"
    (folder / "bad_2_supporter.json").write_text(json.dumps(bad))
    bad = copy.deepcopy(data)
    bad["objects"][0]["type"] = "shop:NoSuchProduct"
    (folder / "bad_3_unknown_class.json").write_text(json.dumps(bad))
    bad = dict(data, format="nrp-trace/9")
    (folder / "bad_4_format.json").write_text(json.dumps(bad))
    bad = {k: v for k, v in data.items() if k != "objects"}
    (folder / "bad_5_no_objects.json").write_text(json.dumps(bad))


def run(folder: Path, out: Path, args: argparse.Namespace) -> tuple[float, subprocess.CompletedProcess]:
    argv = [sys.executable, "-m", "nrp.api.cli", "batch", str(folder), "--scene", args.scene, "-o", str(out),
            "--workers", str(args.workers)] + (["--simulate"] if args.simulate else [])
    t0 = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT)
    return time.perf_counter() - t0, proc


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--scene", default="lab")
    parser.add_argument("--simulate", action="store_true", help="also execute the programs (Table 4.1/4.2)")
    parser.add_argument("--keep", help="use this folder (traces/ and out/) and keep it")
    args = parser.parse_args()
    base = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="nrp-batch-"))
    folder, out = base / "traces", base / "out"
    shutil.rmtree(base, ignore_errors=True)
    folder.mkdir(parents=True)
    make_traces(folder)
    print(f"{len(list(folder.glob('*.json')))} traces in {folder}")

    first, proc = run(folder, out, args)
    print(proc.stdout)
    print(proc.stderr)
    errors = json.loads((out / "errors.json").read_text())
    programs = len(list(out.glob("*/program.json")))
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("*/result.json")}
    second, proc2 = run(folder, out, args)
    untouched = stamps == {p: p.stat().st_mtime_ns for p in out.glob("*/result.json")}
    print(proc2.stdout.strip().splitlines()[-2])
    print(f"\nfirst run: {first:.1f} s wall ({args.workers} workers, 2-core CPU), {programs} programs, "
          f"{len(errors)} error entries")
    print(f"rerun: {second:.1f} s wall, result files untouched: {untouched}")
    ok = programs == 55 and len(errors) == 5 and untouched and "0 converted now, 60 already done" in proc2.stdout
    print("OK" if ok else "NOT OK")
    if not args.keep:
        shutil.rmtree(base, ignore_errors=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
