# The itdnet service (docs/service.md). `make image` builds it with podman, with no image
# registry needed (scripts/image.sh):
#   BASE:    Debian bookworm from Debian's packages (debootstrap minbase, imported), with
#            OpenBLAS, LAPACK, libgomp and curl;
#   context: the release binary built on a bookworm machine (the same glibc), the ONNX
#            Runtime 1.24.1 library with its OpenVINO provider from the onnxruntime-openvino
#            wheel of the Python environment, and the graphs of onnx/.
#
#   make image
#   podman run -d -p 8080:8080 -v itdnet-data:/var/lib/itdnet --name itdnet itdnet
#   podman exec itdnet itdnet keys create --data /var/lib/itdnet --name me --scope write

ARG BASE=localhost/itdnet-base:bookworm
FROM ${BASE}
RUN useradd --system --uid 10001 --home-dir /var/lib/itdnet --shell /usr/sbin/nologin itdnet \
    && mkdir -p /var/lib/itdnet \
    && chown itdnet:itdnet /var/lib/itdnet
COPY onnxruntime/ /opt/onnxruntime/lib/
COPY itdnet /usr/local/bin/itdnet
# The shipped graphs: manifest.json, ldr.onnx, lpr.onnx (checked against the manifest at start).
COPY onnx/ /opt/itdnet/onnx/
ENV ORT_DYLIB_PATH=/opt/onnxruntime/lib/libonnxruntime.so.1.24.1 \
    LD_LIBRARY_PATH=/opt/onnxruntime/lib \
    RUST_LOG=info,ort=warn \
    ITDNET_ADDR=0.0.0.0:8080 \
    ITDNET_DATA=/var/lib/itdnet \
    ITDNET_MODELS=/opt/itdnet/onnx
USER itdnet
WORKDIR /var/lib/itdnet
VOLUME ["/var/lib/itdnet"]
EXPOSE 8080
# Healthy once the maps and graphs are loaded (/readyz), not merely alive (/healthz).
HEALTHCHECK --interval=10s --timeout=3s --start-period=120s --retries=3 \
    CMD curl -fsS http://127.0.0.1:8080/readyz || exit 1
# SIGTERM (podman stop) drains the requests in flight and snapshots the maps.
STOPSIGNAL SIGTERM
ENTRYPOINT ["itdnet"]
CMD ["serve"]
