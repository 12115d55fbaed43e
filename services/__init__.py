"""Transports around the mocaplabel core: REST (api) and gRPC (rpc)."""
