"""``python -m gearshift_cli``: the ``gearshift`` command."""

from gearshift_cli.main import main

raise SystemExit(main())
