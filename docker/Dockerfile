# The adhesion package with all its services; one image, the command picks the service.
FROM python:3.11-slim
ENV PYTHONUNBUFFERED=1 NUMBA_CACHE_DIR=/var/cache/numba MPLBACKEND=Agg
WORKDIR /app
COPY pyproject.toml README.md ./
COPY adhesion ./adhesion
COPY services ./services
COPY dashboard ./dashboard
RUN pip install --no-cache-dir . && mkdir -p /var/cache/numba /data \
    && python -c "from adhesion.scenario import load_scenario; from adhesion.simulate import simulate; simulate(load_scenario('ch5_base', {'duration': 0.05}))"
VOLUME ["/data"]
# services read their settings from the command line; compose passes them from the environment
ENTRYPOINT ["adhesion"]
CMD ["--help"]
