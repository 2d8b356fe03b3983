# The simulated pair over an impaired link: the master and the slave on two private networks
# joined only through teleop-relay, images built by docker/build.sh (no registry involved).
# Run through docker/run-relay-pair.sh, or by hand:
#   RELAY_PRESET=cellular LINK_RTT_MS=200 docker-compose -f docker/compose.relay.yml up
# Summaries and MCAP recordings (and the relay's summary) land in docker/out/ (bind mount).
#
# RELAY_PRESET         a shipped profile: wifi (default), campus, cellular, congested, satellite,
#                      intercontinental (teleop-relay --preset)
# RELAY_CUT_AT_S/_FOR_S a scheduled cut of both directions (default: at 3600 s, i.e. none)
# RELAY_CUT_KIND       partition (default: silent, sockets stay up) or reset
# LINK_RTT_MS          the stations' --link-rtt-ms: the longest round trip expected (25)
# SLAVE_DURATION / MASTER_DURATION / RELAY_DURATION (s) bound the run; the master stops
# first so the slave's summary covers the whole session, the relay last.
version: "3.8"

services:
  slave:
    image: ${STATION_IMAGE:-manip-teleop/station:latest}
    hostname: slave
    command:
      - /usr/local/bin/slave-station
      - --listen
      - tcp/0.0.0.0:7447
      - --link-rtt-ms
      - "${LINK_RTT_MS:-25}"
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
    networks: [slave_side]
    stop_grace_period: 5s

  relay:
    image: ${RELAY_IMAGE:-manip-teleop/relay:latest}
    hostname: relay
    depends_on: [slave]
    command:
      - /usr/local/bin/teleop-relay
      - --listen
      - tcp/0.0.0.0:7448
      - --forward
      - tcp/slave:7447
      - --preset
      - "${RELAY_PRESET:-wifi}"
      - --seed
      - "${RELAY_SEED:-7}"
      - --cut-at-s
      - "${RELAY_CUT_AT_S:-3600}"
      - --cut-for-s
      - "${RELAY_CUT_FOR_S:-1}"
      - --cut-kind
      - "${RELAY_CUT_KIND:-partition}"
      - --duration
      - "${RELAY_DURATION:-32}"
      - --summary
      - /out/relay.json
    environment:
      RUST_LOG: "${RUST_LOG:-warn}"
    volumes:
      - ./out:/out
    networks: [master_side, slave_side]
    stop_grace_period: 5s

  master:
    image: ${STATION_IMAGE:-manip-teleop/station:latest}
    hostname: master
    depends_on: [relay]
    command:
      - /usr/local/bin/master-station
      - --connect
      - tcp/relay:7448
      - --link-rtt-ms
      - "${LINK_RTT_MS:-25}"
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
    networks: [master_side]
    stop_grace_period: 5s

networks:
  # Private (no route off the host); the only host on both is the relay, so every byte
  # between the stations goes through it.
  master_side:
    driver: bridge
    internal: true
  slave_side:
    driver: bridge
    internal: true
