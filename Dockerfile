# One image for every part of the service; docker-compose.yml picks the command (api, rpc, workers, beat).
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    MOCAPLABEL_HOME=/var/lib/mocaplabel

WORKDIR /app
COPY pyproject.toml README.md* ./
COPY mocaplabel ./mocaplabel
COPY apps ./apps
COPY models_store ./models_store
COPY workers ./workers
COPY services ./services
COPY proto ./proto
RUN pip install . \
 && useradd --system --uid 10001 --home-dir /var/lib/mocaplabel --create-home mocaplabel \
 && mkdir -p /var/lib/mocaplabel/artifacts /var/lib/mocaplabel/beat \
 && chown -R mocaplabel /var/lib/mocaplabel

USER mocaplabel
EXPOSE 8000 50051
HEALTHCHECK --interval=15s --timeout=5s --start-period=30s --retries=3 \
  CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4)"
CMD ["uvicorn", "services.api.main:app", "--host", "0.0.0.0", "--port", "8000", "--workers", "2"]
