"""Test-session settings shared by every test module.

The suite runs on two worker processes (pytest-xdist, ``-n 2 --dist loadgroup`` in pyproject.toml):
tests go to whichever worker is free, except that the tests of a module that share a module-scoped
fixture (an export of every bundle, a fit, a set of runs) are kept on one worker, so the fixture is
built once, not once per worker.  ``python -m pytest -n 0`` runs everything in
one process, in file order.
"""
from __future__ import annotations

import pytest

_SHARED_SCOPES = ("module", "class", "package")


def pytest_configure(config):
    config.addinivalue_line("markers", "xdist_group(name): run the tests of one group on one worker")


def pytest_collection_modifyitems(config, items):
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        if info is None:
            continue
        for name in info.names_closure:
            defs = info.name2fixturedefs.get(name) or ()
            if any(d.scope in _SHARED_SCOPES and d.baseid for d in defs):
                item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))
                break
