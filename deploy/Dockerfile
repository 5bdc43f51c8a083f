# The trunkplan image: the service, the planner and Ray (the [ray] extra). One image for every role in
# deploy/compose.yaml: `trunkplan serve` (an API replica), `ray start --head` and `ray start` (the
# planner nodes run the same code: Ray actors import trunkplan from this image).
#
#   docker build -f deploy/Dockerfile -t trunkplan .      (from the repository root)
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    RAY_USAGE_STATS_ENABLED=0 \
    # compiled collision kernels are cached here (numba), so a restarted container starts warm
    NUMBA_CACHE_DIR=/var/cache/trunkplan/numba

# libgl/libglib: trimesh's and OMPL's wheels link them; curl: the container health checks
RUN apt-get update \
 && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 curl \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /src
COPY . /src/trunkplan
RUN pip install "/src/trunkplan[ray]" && rm -rf /src \
 && useradd --system --create-home --home-dir /home/trunkplan trunkplan \
 && mkdir -p /var/cache/trunkplan/numba && chown -R trunkplan /var/cache/trunkplan
USER trunkplan
WORKDIR /home/trunkplan

EXPOSE 8000
CMD ["trunkplan", "serve", "--host", "0.0.0.0", "--port", "8000"]
