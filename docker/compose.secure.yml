# The secure variant of compose.yml (an override: `-f compose.yml -f compose.secure.yml`):
# both stations on QUIC with mutual TLS 1.3 and access control, from the certificates and Zenoh
# configurations `teleop-certs` wrote to docker/out/certs (docker/run-pair.sh with SECURE=1
# makes them: rig `docker`, the slave dialled as quic/slave:7447). The files name each other
# relative to the container's working directory `/`, where ./out/certs is mounted as /certs.
# Each station refuses to start unless its session is the secure profile (--require-secure).
version: "3.8"

services:
  slave:
    working_dir: /
    command:
      - /usr/local/bin/slave-station
      - --config
      - /certs/slave.json5
      - --require-secure
      - --rig
      - docker
      - --duration
      - "${SLAVE_DURATION:-30}"
      - --summary
      - /out/slave.json
      - --record
      - /out/slave.mcap
    volumes:
      - ./out:/out
      - ./out/certs:/certs:ro

  master:
    working_dir: /
    command:
      - /usr/local/bin/master-station
      - --config
      - /certs/master.json5
      - --require-secure
      - --rig
      - docker
      - --duration
      - "${MASTER_DURATION:-28}"
      - --summary
      - /out/master.json
      - --record
      - /out/master.mcap
    volumes:
      - ./out:/out
      - ./out/certs:/certs:ro
