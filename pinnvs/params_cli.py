"""``python -m pinnvs params``: the paper's Table I beside the values we use."""
from __future__ import annotations

import argparse
import dataclasses
import json

from .params import CAMERA, EXPERIMENT, LOOP_RATES, NMPC, TABLE_I, TABLE_I_PRINTED_JY


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print as JSON")


def table() -> list[tuple[str, str, str, str]]:
    """Rows (parameter, paper, ours, unit)."""
    return [
        ("m", "1.5", f"{TABLE_I.mass_kg}", "kg"),
        ("g", "9.8", f"{TABLE_I.g_mps2}", "m/s^2"),
        ("J_x", "0.0150", f"{TABLE_I.Jx_kgm2}", "kg m^2"),
        ("J_y", f"{TABLE_I_PRINTED_JY}", f"{TABLE_I.Jy_kgm2}", "kg m^2 (printed value unphysical)"),
        ("J_z", "0.0300", f"{TABLE_I.Jz_kgm2}", "kg m^2"),
        ("f", "27 mm", f"{CAMERA.f_px:.1f} px at {CAMERA.width_px}x{CAMERA.height_px}",
         "35 mm-equivalent -> px"),
        ("outer loop", "50", f"{LOOP_RATES.outer_hz:g}", "Hz"),
        ("inner loop", "250", f"{LOOP_RATES.inner_hz:g}", "Hz"),
        ("NMPC horizon", "1", f"{NMPC.horizon_s:g}", "s"),
        ("n (POIs)", "4", f"{NMPC.n_points}", "-"),
        ("m (Eq. 20)", "3", f"{NMPC.weight_exponent_m}", "-"),
    ]


def run(args: argparse.Namespace) -> int:
    if args.json:
        print(json.dumps({"multirotor": dataclasses.asdict(TABLE_I),
                          "loop_rates": dataclasses.asdict(LOOP_RATES),
                          "nmpc": dataclasses.asdict(NMPC),
                          "experiment": dataclasses.asdict(EXPERIMENT)}, indent=2))
        return 0
    rows = [("parameter", "paper", "ours", "unit / note")] + table()
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    for r in rows:
        print("  ".join(s.ljust(w) for s, w in zip(r, widths)))
    return 0
