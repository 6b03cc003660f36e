"""``python -m corridor_sdk``: serve a built-in example policy (``--help``)."""

from .cli import main

raise SystemExit(main())
