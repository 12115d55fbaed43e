"""``python -m services.rpc``: the server on its own (same options as ``mocaplabel rpc``)."""

from mocaplabel.cli.rpc import rpc

if __name__ == "__main__":
    rpc(prog_name="python -m services.rpc")
