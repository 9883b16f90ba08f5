# The service with its data volume and health check (`make image` builds the image first):
#
#   podman-compose -f deploy/compose.yaml up -d     # or: docker compose -f deploy/compose.yaml up -d
#   podman exec itdnet itdnet keys create --data /var/lib/itdnet --name me --scope write
#
# The first start builds no map; mount a KITTI-layout dataset and set ITDNET_SEED_DATASET
# and ITDNET_SEED_SEQ (below, commented) to have it build the default map from it.
services:
  itdnet:
    image: localhost/itdnet:latest
    container_name: itdnet
    # The host's loopback only: keys are bearer tokens and this is plain HTTP, so a TLS
    # proxy in front (and its scrape target for Prometheus) opens it to a network.
    ports:
      - "127.0.0.1:8080:8080"
    volumes:
      - itdnet-data:/var/lib/itdnet
      # - ../out/twin:/twin:ro
    environment:
      ITDNET_WORKERS: "2"
      ITDNET_THREADS: "2"
      # ITDNET_SEED_DATASET: /twin
      # ITDNET_SEED_SEQ: "07"
    # podman's default open-files limit is above what some hosts allow a container.
    ulimits:
      nofile: 20000
      nproc: 4096
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/readyz"]
      interval: 10s
      timeout: 3s
      start_period: 120s
      retries: 3
    stop_signal: SIGTERM
    stop_grace_period: 40s
    restart: unless-stopped
volumes:
  itdnet-data:
