#!/usr/bin/env python3
"""Regenerate urdf/kamambare.urdf from urdf/kamambare.urdf.xacro (same as `kamambare urdf`)."""

from kamambare.robot.model import URDF_PATH, generate_urdf

if __name__ == "__main__":
    generate_urdf()
    print(f"wrote {URDF_PATH}")
