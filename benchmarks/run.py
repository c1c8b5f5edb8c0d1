"""Run the benchmarks: `python benchmarks/run.py [NAME...]`.

Each `bench_<name>.py` here has `run() -> Iterable[dict]`; every figure is
printed as one JSON object on its own line with `name`, `value`, `unit`
and, where a peer ran in the same run, `peer`, `peer_value`, `ratio`.
Progress goes to stderr so stdout stays machine-readable.
"""

from __future__ import annotations

import importlib.util
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def available() -> dict[str, Path]:
    return {p.stem.removeprefix("bench_"): p for p in sorted(HERE.glob("bench_*.py"))}


def load(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main(argv: list[str]) -> int:
    benches = available()
    names = argv or list(benches)
    unknown = [n for n in names if n not in benches]
    if unknown:
        print(f"unknown benchmark(s) {unknown}; available: {', '.join(benches)}", file=sys.stderr)
        return 2
    sys.path.insert(0, str(HERE.parent))
    for name in names:
        print(f"# {name} ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        for fig in load(benches[name]).run():
            if "peer_value" in fig and fig.get("peer_value") and "ratio" not in fig:
                fig["ratio"] = round(fig["value"] / fig["peer_value"], 3)
            print(json.dumps(fig), flush=True)
        print(f"# {name} took {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
