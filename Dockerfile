# The itdnet service (docs/service.md). Three stages:
#   builder: the Rust binary, with cmake, g++ and OpenBLAS/LAPACK for the bundled faiss;
#   ort:     the ONNX Runtime library (with the OpenVINO provider) from its PyPI wheel;
#   runtime: slim Debian, the binary, the library, the graphs of onnx/, a non-root user.
#
#   docker build -t itdnet .
#   docker run -p 8080:8080 -v itdnet-data:/var/lib/itdnet itdnet
#   docker run -v itdnet-data:/var/lib/itdnet itdnet keys create --data /var/lib/itdnet --name me --scope write

FROM rust:1.95-bookworm AS builder
RUN apt-get update \
    && apt-get install -y --no-install-recommends cmake g++ make libopenblas-dev liblapack-dev pkg-config \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
# Cargo.toml names the benches; the manifest does not load without them.
COPY Cargo.toml Cargo.lock ./
COPY src src
COPY api api
COPY benches benches
RUN cargo build --release --locked --bin itdnet

FROM python:3.11-slim-bookworm AS ort
# The wheel DESIGN.md measured: ONNX Runtime 1.24.1 with the OpenVINO provider bundled.
RUN pip install --no-cache-dir onnxruntime-openvino==1.24.1 \
    && mkdir /ort \
    && cp -a /usr/local/lib/python3.11/site-packages/onnxruntime/capi/*.so* /ort/

FROM debian:bookworm-slim AS runtime
RUN apt-get update \
    && apt-get install -y --no-install-recommends libopenblas0 liblapack3 libgomp1 curl ca-certificates \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --home-dir /var/lib/itdnet --shell /usr/sbin/nologin itdnet \
    && mkdir -p /var/lib/itdnet \
    && chown itdnet:itdnet /var/lib/itdnet
COPY --from=ort /ort/ /opt/onnxruntime/lib/
COPY --from=builder /src/target/release/itdnet /usr/local/bin/itdnet
# The shipped graphs: manifest.json, ldr.onnx, lpr.onnx (checked against the manifest at start).
COPY onnx/ /opt/itdnet/onnx/
ENV ORT_DYLIB_PATH=/opt/onnxruntime/lib/libonnxruntime.so.1.24.1 \
    LD_LIBRARY_PATH=/opt/onnxruntime/lib \
    RUST_LOG=info,ort=warn
USER itdnet
WORKDIR /var/lib/itdnet
VOLUME ["/var/lib/itdnet"]
EXPOSE 8080
# Healthy once the maps and graphs are loaded (/readyz), not merely alive (/healthz).
HEALTHCHECK --interval=10s --timeout=3s --start-period=120s --retries=3 \
    CMD curl -fsS http://127.0.0.1:8080/readyz || exit 1
# SIGTERM (docker stop) drains the requests in flight and snapshots the maps.
STOPSIGNAL SIGTERM
ENTRYPOINT ["itdnet"]
CMD ["serve", "--addr", "0.0.0.0:8080", "--data", "/var/lib/itdnet", "--models", "/opt/itdnet/onnx"]
