# Simulated master/slave pair on a private compose network, image built by docker/build.sh
# (no registry involved). Run through docker/run-pair.sh, or by hand:
#   docker-compose -f docker/compose.yml up      (or `docker compose ...`)
# Summaries and MCAP recordings land in docker/out/ (bind mount).
#
# SLAVE_DURATION / MASTER_DURATION (seconds) bound the run; the master stops first so the
# slave's summary covers the whole session.
version: "3.8"

services:
  slave:
    image: ${STATION_IMAGE:-manip-teleop/station:latest}
    hostname: slave
    command:
      - /usr/local/bin/slave-station
      - --listen
      - tcp/0.0.0.0:7447
      - --duration
      - "${SLAVE_DURATION:-30}"
      - --summary
      - /out/slave.json
      - --record
      - /out/slave.mcap
    environment:
      RUST_LOG: "${RUST_LOG:-warn}"
    volumes:
      - ./out:/out
    networks: [teleop]
    stop_grace_period: 5s

  master:
    image: ${STATION_IMAGE:-manip-teleop/station:latest}
    hostname: master
    depends_on: [slave]
    command:
      - /usr/local/bin/master-station
      - --connect
      - tcp/slave:7447
      - --duration
      - "${MASTER_DURATION:-28}"
      - --summary
      - /out/master.json
      - --record
      - /out/master.mcap
    environment:
      RUST_LOG: "${RUST_LOG:-warn}"
    volumes:
      - ./out:/out
    networks: [teleop]
    stop_grace_period: 5s

networks:
  teleop:
    # Private: no route off the host, only the two stations and Docker's embedded DNS.
    driver: bridge
    internal: true
