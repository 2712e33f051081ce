"""``python -m vlmsafe_wrappers``: the ``vlmsafe`` command, for environments where its script is not on PATH."""

import sys

from vlmsafe_wrappers.cli.main import main

if __name__ == "__main__":
    sys.exit(main())
