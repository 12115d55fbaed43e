"""Build hook: compile proto/mocaplabel/v1/labelling.proto into services/rpc/gen/ at build/install time.

Everything else about the project is in pyproject.toml. The stubs are generated, never committed or
hand-edited; ``services.rpc.stubs`` regenerates them on import only if the .proto changed since.
"""

from __future__ import annotations

import sys
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py


class BuildWithStubs(build_py):
    def run(self) -> None:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        try:
            import services.rpc.stubs  # noqa: F401  (importing it compiles the .proto into gen/)
        except ImportError as exc:  # grpcio(-tools) absent from the build environment
            print(f"warning: gRPC stubs not generated at build time ({exc}); they will be on first use")
        finally:
            sys.path.pop(0)
        super().run()


setup(cmdclass={"build_py": BuildWithStubs})
