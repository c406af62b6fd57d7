# mosquitto + emulator + daemon on one bridge network. `docker compose up` flies the bundled emulator.
name: coop-uav-tracking

services:
  mosquitto:
    image: eclipse-mosquitto:2
    command: ["mosquitto", "-c", "/mosquitto-no-auth.conf"]
    ports:
      - "127.0.0.1:1883:1883"
    restart: unless-stopped

  emulator:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    entrypoint: ["autopilot-sim"]
    command:
      - "--aircraft=2"
      - "--host=0.0.0.0"
      - "--gcs=gcs:14550"
      - "--rtf=1"
      - "--target=constant-velocity"
      - "--truth-log=/data/truth.jsonl"
    volumes:
      - runs:/data
    restart: "no"

  gcs:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command:
      - "run"
      - "--link-listen=0.0.0.0:14550"
      - "--mqtt-enabled=true"
      - "--mqtt-host=mosquitto"
      - "--run-log=/data/run.jsonl"
      - "--tlog=/data/run.tlog"
      - "--recorder-log-json=true"
      # the emulator's altitudes: with them configured every planner (full team and the teams left
      # after a loss) is built at start-up, not on the tick path
      - "--planner-altitudes-m=40,45"
    depends_on:
      - mosquitto
    volumes:
      - runs:/data
    stop_signal: SIGTERM
    stop_grace_period: 10s
    restart: unless-stopped

volumes:
  runs:
