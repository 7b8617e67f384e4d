"""The shipped example scenarios (kamambare/data/examples/*.toml): ``kamambare scenario
--example NAME`` prints one; ``--example list`` lists them with their descriptions."""

from __future__ import annotations

import tomllib
from importlib.resources import files

from ..errors import InputError


def example_names() -> list[str]:
    """The names of the shipped examples (their file names without ``.toml``), sorted."""
    root = files("kamambare.data").joinpath("examples")
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def example_text(name: str) -> str:
    """The text of example ``name``; ``"list"`` gives the list of names and descriptions.
    An unknown name raises InputError naming the ones there are."""
    names = example_names()
    if name == "list":
        rows = []
        for n in names:
            doc = tomllib.loads(example_text(n))
            rows.append(f"{n:20s} {doc.get('description', '')}")
        return "\n".join(rows) + "\n"
    if name not in names:
        raise InputError(f"no example {name!r}; the examples are {names} (or `list`)", key="--example")
    return files("kamambare.data").joinpath("examples", f"{name}.toml").read_text(encoding="utf-8")
