"""The Python policy SDK, re-exported: it is the package ``corridor_sdk`` (``pip install ./sdk``),
which needs neither this package nor its compiled extension. Kept so that ``corridor_vla.sdk``
and ``python -m corridor_vla.sdk`` go on working; new code imports ``corridor_sdk``."""

from corridor_sdk import *  # noqa: F401,F403
from corridor_sdk import __all__  # noqa: F401
from corridor_sdk.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
