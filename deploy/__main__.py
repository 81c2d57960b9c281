"""``python -m deploy`` is the ``dynobs`` command."""

from deploy.cli import main

raise SystemExit(main())
