"""Print a results.json's energies per stage: Joule loss, holding, battery energy and charge,
the energy balance's residual, the drive model's smoothing (the exact switching model's loss for
the same motion, its relative difference and the band ω it was solved at), the active
constraints and (with grid_check) the grid estimate.

    python scripts/drive_summary.py OUT/results.json [OTHER/results.json]
"""

from __future__ import annotations

import json
import sys


def summary(path: str) -> None:
    doc = json.load(open(path))
    print(f"== {path}")
    print(f"{'stage':12s} {'Joule[J]':>9s} {'hold[J]':>8s} {'battery[J]':>10s} {'charge[mAh]':>11s} "
          f"{'balance resid':>13s} {'exact-model J':>13s} {'smooth err':>10s} {'ω[rad/s]':>9s} {'t_proc[s]':>9s}"
          f"  active (window/current/voltage/total/via)")
    for s in doc["stages"]:
        eb = s.get("energy_balance", {})
        st = eb.get("stage", {})
        ds = eb.get("drive_solve", {})
        c = s.get("active_constraints", {}).get("counts", {})
        rows = s.get("active_constraints", {}).get("rows", {})
        act = "/".join(f"{c.get(k, 0)}:{rows.get(k, 0)}" for k in ("window", "current", "voltage", "total_current",
                                                                    "via_point"))
        print(f"{s['name']:12s} {s['joule_energy_J']:9.4f} {s['holding_joule_energy_J']:8.3f} "
              f"{s.get('battery_energy_J', float('nan')):10.3f} {1000 * s['charge_Ah']:11.4f} "
              f"{st.get('residual_J', float('nan')):13.2e} {ds.get('exact_model_joule_J', float('nan')):13.4f} "
              f"{100 * ds.get('smoothing_relative_error', float('nan')):9.3f}% "
              f"{ds.get('smoothing_speed_rad_s', float('nan')):9.2e} {s.get('t_proc_s', float('nan')):9.2f}  {act}")
        g = s.get("grid_error_estimate")
        if g:
            print(f"{'':12s} grid: N={g['N']} {g['joule_J']:.4f} J, {g.get('reference', 'double')} N={g.get('N_reference', g.get('N_fine'))} {g.get('joule_reference_J', g.get('joule_fine_J')):.4f} J, "
                  f"change {100 * g['relative_change']:.2f} %")
    t = doc["totals"]
    print(f"{'total':12s} {t['joule_energy_J']:9.4f} {t['holding_joule_energy_J']:8.3f} "
          f"{t.get('battery_energy_J', float('nan')):10.3f} {1000 * t['charge_Ah']:11.4f}   "
          f"(armature charge {1000 * t.get('armature_charge_Ah', float('nan')):.1f} mAh)")
    if "drive_smoothing_error_J" in t:
        print(f"{'':12s} drive model: exact switching model {t['drive_exact_model_joule_J']:.4f} J, smoothing error "
              f"{t['drive_smoothing_error_J']:+.4f} J (largest per stage {100 * t['drive_smoothing_relative_error_max']:.3f} %)")


if __name__ == "__main__":
    for p in sys.argv[1:]:
        summary(p)
