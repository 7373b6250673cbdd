"""Example files installed with warpmoth (``warpmoth.examples``): scan specs ``scan_<name>.toml`` (run with
``warpmoth scan --example <name>``, underscores written as hyphens) and the script tutorial ``tutorial.py``."""

from importlib import resources


def scan_examples() -> dict[str, str]:
    """Example scan name (e.g. ``phase-alpha1``) -> file name in this package."""
    out = {}
    for p in resources.files(__name__).iterdir():
        if p.name.startswith("scan_") and p.name.endswith(".toml"):
            out[p.name[5:-5].replace("_", "-")] = p.name
    return dict(sorted(out.items()))


def example_path(name: str):
    """A Traversable of the example scan spec ``name`` (see :func:`scan_examples`)."""
    return resources.files(__name__).joinpath(scan_examples()[name])
