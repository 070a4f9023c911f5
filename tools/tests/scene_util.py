"""Tiny hand-written Mitsuba scenes for converter tests (written to a temporary folder)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["write_scene", "sensor_xml", "floor_xml", "run_cli", "RELIGHT_DIFFUSE", "TINY_SCENES"]

#: The demo scenes' tiny variants, baked once per test session (conftest.py).
TINY_SCENES = ("bathroom-small-tiny", "bathroom-big-tiny", "curved-tiny")

RELIGHT_DIFFUSE = ('<bsdf type="relight"><rgb name="base_color" value="0.5, 0.5, 0.5"/>'
                   '<float name="reflectivity" value="0.0"/></bsdf>')


def sensor_xml(origin=(0, 3, 0.001), target=(0, 0, 0), up=(0, 0, -1), fov=60.0, width=32, height=24) -> str:
    o = ", ".join(map(str, origin))
    t = ", ".join(map(str, target))
    u = ", ".join(map(str, up))
    return (f'<sensor type="perspective"><float name="fov" value="{fov}"/>'
            f'<transform name="to_world"><lookat origin="{o}" target="{t}" up="{u}"/></transform>'
            f'<film type="hdrfilm"><integer name="width" value="{width}"/><integer name="height" value="{height}"/>'
            '<rfilter type="box"/></film></sensor>')


def floor_xml(half: float = 1.0, sid: str = "Floor", bsdf: str = RELIGHT_DIFFUSE) -> str:
    """A square at y = 0, normal +Y (Mitsuba rectangle rotated -90 degrees about X)."""
    return (f'<shape type="rectangle" id="{sid}"><transform name="to_world"><scale value="{half}"/>'
            f'<rotate x="1" angle="-90"/></transform>{bsdf}</shape>')


def write_scene(folder: Path, name: str, body: str, sensor: str | None = None) -> Path:
    """Write ``<scene>`` with ``body`` (shapes, emitters) and a sensor; returns the file path."""
    p = Path(folder) / f"{name}.xml"
    p.write_text('<?xml version="1.0"?>\n<scene version="3.0.0">\n' + (sensor or sensor_xml()) + "\n" + body
                 + "\n</scene>\n")
    return p


def run_cli(argv: list[str]) -> int:
    """Run one relight_tools command the way ``relight`` does (its parser holds only these commands,
    so the test does not depend on the other plugins): ValueError → message on stderr, exit 1."""
    import argparse
    import sys

    from relight_tools.cli import add_commands

    p = argparse.ArgumentParser(prog="relight")
    sub = p.add_subparsers(dest="cmd", required=True)
    add_commands(sub)
    a = p.parse_args(argv)
    try:
        return int(a.fn(a))
    except ValueError as e:
        print(f"relight {a.cmd}: {e}", file=sys.stderr)
        return 1
