"""Contract tests, importable (as ``optuna.testing``): what every registered controller, plant model
and executor must do.  Each ``check_*`` function runs one clause of a contract and raises
``AssertionError`` naming what broke; the project's tests parametrize them over the registries, so
a third plant model, controller or executor gets every physics and behaviour test by registering.

* :mod:`pneumaopt.testing.controllers` — closed-loop step, settings round trip, unknown settings;
* :mod:`pneumaopt.testing.models` — flow signs, p·V^γ conservation with closed valves, never above
  supply, the balance of a chamber with both its valves open;
* :mod:`pneumaopt.testing.executors` — results in task order, a failure is an outcome, timeouts.

The functions need pytest only where they say so; they never import ``identification`` or ``tuning``.
"""
