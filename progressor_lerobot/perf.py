"""One table of the project's performance ratios, each measured side by side in one run.

Every ``benchmarks/*.py`` script prints a line containing the word ``ratio`` and the number; this
runs them one after the other (never in parallel: they compare timings on the same machine) and
collects those lines with the script's target.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time

from progressor_lerobot.paths import PROJECT_ROOT

# script -> (what the ratio is, target as text)
BENCHMARKS = {
    "annotation_throughput.py": ("annotation frames/s : bare encoder frames/s", ">= 0.9"),
    "rwr_overhead.py": ("RWR-ACT step time : ACT step time", "<= 1.02"),
    "pretrain_throughput.py": ("loader triplets/s : training-step triplets/s", ">= 1.5"),
}
# Paper-sized settings for a GPU run (each script's defaults are CPU-sized).
GPU_ARGS = {
    "annotation_throughput.py": ["--device", "cuda", "--variant", "epic", "--image-size", "224", "--batch-size", "128"],
    "rwr_overhead.py": ["--device", "cuda", "--batch-size", "64", "--image-size", "96", "--dim-model", "512",
                        "--feedforward", "3200"],
    "pretrain_throughput.py": ["--device", "cuda", "--model", "epic", "--batch-size", "128", "--num-workers", "8"],
}
_RATIO = re.compile(r"ratio[^0-9-]*(-?\d+(?:\.\d+)?)", re.IGNORECASE)


def parse_ratio(output: str) -> float | None:
    """The number on the last line of ``output`` that mentions ``ratio``."""
    found = [float(m.group(1)) for line in output.splitlines() if (m := _RATIO.search(line))]
    return found[-1] if found else None


def run_perf_table(extra_args: dict[str, list[str]] | None = None) -> str:
    rows = ["| benchmark | ratio | target | seconds |", "|---|---|---|---|"]
    for script, (what, target) in BENCHMARKS.items():
        path = PROJECT_ROOT / "benchmarks" / script
        if not path.exists():
            rows.append(f"| {what} | missing ({script}) | {target} | |")
            continue
        start = time.perf_counter()
        proc = subprocess.run([sys.executable, str(path), *(extra_args or {}).get(script, [])],
                              capture_output=True, text=True)
        seconds = time.perf_counter() - start
        ratio = parse_ratio(proc.stdout)
        shown = f"{ratio:.3f}" if ratio is not None and proc.returncode == 0 else f"failed (exit {proc.returncode})"
        rows.append(f"| {what} | {shown} | {target} | {seconds:.0f} |")
    return "\n".join(rows)
