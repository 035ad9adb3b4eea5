# One image for every role: the batch jobs (ingest, features, sim collect), the
# nightly rebuild, the Flight SQL endpoint, and the Ballista scheduler and executors.
#   docker build -f deploy/Dockerfile -t ghcr.io/raidstore/raidstore:0.1.0 .
#   docker build -f deploy/Dockerfile --build-arg ORT=onnxruntime-gpu==1.32.0 \
#       --build-arg BASE=nvidia/cuda:12.8.1-cudnn-runtime-ubuntu24.04 \
#       -t ghcr.io/raidstore/raidstore:0.1.0-cuda .
# The repo builds in /opt/raidstore in both stages: the binaries find libtorch and
# ONNX Runtime in the .venv beside them there (build.rs's rpath, the ort loader).
ARG BASE=debian:trixie-slim

FROM rust:1.95-trixie AS build
ARG ORT=onnxruntime==1.32.0
RUN apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
        libhdf5-dev pkg-config python3-venv && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/raidstore
COPY . .
RUN python3 -m venv .venv \
    && .venv/bin/pip install --no-cache-dir torch==2.13.0 "$ORT" \
    && ln -sfn "$(.venv/bin/python -c 'import os, torch; print(os.path.dirname(torch.__file__))')" .venv/libtorch \
    && cargo build --release --bin raidstore --bin raidstore-torch

FROM ${BASE}
RUN apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
        libhdf5-310 python3 ca-certificates && rm -rf /var/lib/apt/lists/* || \
    (apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
        'libhdf5-*' python3 ca-certificates && rm -rf /var/lib/apt/lists/*)
WORKDIR /opt/raidstore
COPY --from=build /opt/raidstore/.venv /opt/raidstore/.venv
COPY --from=build /opt/raidstore/target/release/raidstore /opt/raidstore/target/release/raidstore-torch /opt/raidstore/bin/
ENV PATH=/opt/raidstore/bin:$PATH
ENTRYPOINT ["raidstore"]
