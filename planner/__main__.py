"""``python -m planner``: the ``uavplan`` command (see :mod:`planner.cli`)."""

from planner.cli import main

if __name__ == "__main__":  # also guards re-imports by spawned worker processes
    raise SystemExit(main())
