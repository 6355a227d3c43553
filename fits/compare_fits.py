"""Compare two sets of reconstructions (fit.json files per flight): each parameter's change in
units of its honest sigma, and the RMS and convergence beside it.

Usage::

    .venv/bin/python fits/compare_fits.py OLD_DIR NEW_DIR [--out FILE.md] [--suffix _tipoff_moment]

Reads ``<DIR>/<TEST><suffix>.json`` for every flight present in both folders (``fits/results``
holds them; ``git show REV:fits/results/CDT39.json > old/CDT39.json`` recovers an earlier set).
The change is ``(new - old) / sqrt(sigma_old^2 + sigma_new^2)``: two fits of the same data
whose sigmas are honest differ by well under 1 of these when only the code path changed.
Writes a Markdown table (stdout, or ``--out`` written atomically).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from reconstruct_all import ORDER

from cpasjax.errors import DataError
from cpasjax.io.atomic import atomic_write_text
from cpasjax.io.inputs import read_json_file


def _load(path: Path) -> dict:
    return read_json_file(path, "a fit.json")


def compare(old: dict, new: dict) -> list[tuple[str, float, float, float, float, float]]:
    """(name, old value, new value, old sigma, new sigma, change in combined sigmas) per
    parameter fitted in both."""
    rows = []
    for k, po in old["parameters"].items():
        pn = new["parameters"].get(k)
        if pn is None or not (po.get("free", True) and pn.get("free", True)):
            continue
        so, sn = float(po.get("sigma") or 0.0), float(pn.get("sigma") or 0.0)
        s = math.hypot(so, sn)
        d = (float(pn["value"]) - float(po["value"])) / s if s > 0 else math.nan
        rows.append((k, float(po["value"]), float(pn["value"]), so, sn, d))
    return rows


def table(old_dir: Path, new_dir: Path, suffix: str = "") -> str:
    names = [t for t in ORDER if (old_dir / f"{t}{suffix}.json").exists()]
    names = [t for t in names if (new_dir / f"{t}{suffix}.json").exists()]
    if not names:
        raise SystemExit(f"error: no <TEST>{suffix}.json in both {old_dir} and {new_dir}")
    L = [
        f"# Reconstructions compared: {old_dir} -> {new_dir}",
        "",
        "Change of each parameter in units of sqrt(sigma_old^2 + sigma_new^2) (honest sigmas);",
        "|change| < 1 everywhere means the two runs agree within what each claims.",
        "",
        "| test | largest |change| (parameter) | changes (parameter: old -> new, change) "
        "| RMS q old -> new (deg/s) | converged old -> new |",
        "|---|---|---|---|---|",
    ]
    for t in names:
        o, n = _load(old_dir / f"{t}{suffix}.json"), _load(new_dir / f"{t}{suffix}.json")
        rows = compare(o, n)
        worst = max(rows, key=lambda r: abs(r[5]) if math.isfinite(r[5]) else -1.0)
        parts = ", ".join(f"{k}: {a:.4g} -> {b:.4g} ({d:+.2f})" for k, a, b, _, _, d in rows)
        L.append(
            f"| {t} | {abs(worst[5]):.2f} ({worst[0]}) | {parts} | "
            f"{o['rms']['q_dps']:.3f} -> {n['rms']['q_dps']:.3f} | "
            f"{o.get('converged')} -> {n.get('converged')} |"
        )
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--suffix", default="")
    a = ap.parse_args(argv)
    try:
        text = table(a.old, a.new, a.suffix)
    except DataError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if a.out:
        atomic_write_text(a.out, text)
        print(f"wrote {a.out}")
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
