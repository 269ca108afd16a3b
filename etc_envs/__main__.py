"""``python -m etc_envs``: see :mod:`etc_envs.cli`."""

from etc_envs.cli import main

raise SystemExit(main())
