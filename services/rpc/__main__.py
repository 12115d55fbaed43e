"""``python -m services.rpc [OPTIONS]``: the same as ``mocaplabel rpc [OPTIONS]``, without an install."""

import sys

from apps.cli import main

if __name__ == "__main__":
    main(args=["rpc", *sys.argv[1:]], prog_name="mocaplabel")
