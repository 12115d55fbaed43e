"""gRPC transport: per-frame labelling for real-time clients (``proto/mocaplabel/v1/labelling.proto``).

``server.serve``/``server.run`` start the server; ``client.Labeller`` is the client helper; ``stubs`` holds
the generated protobuf modules.
"""
