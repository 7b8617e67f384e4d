#!/usr/bin/env python3
"""Rewrite kamambare/data/default_scenario.toml from kamambare/gait/walk_design.py's derivation."""

from pathlib import Path

from kamambare.gait.walk_design import default_scenario_toml

if __name__ == "__main__":
    path = Path(__file__).resolve().parent.parent / "kamambare" / "data" / "default_scenario.toml"
    path.write_text(default_scenario_toml())
    print(f"wrote {path}")
