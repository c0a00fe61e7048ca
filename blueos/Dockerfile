# rov-companion as a BlueOS extension. Build from the repository's root (see README,
# "Install on BlueOS"):
#   docker buildx build --platform linux/amd64,linux/arm/v7,linux/arm64 \
#     -f blueos/Dockerfile -t rovcompanion/rov-companion:0.1.0 --push .
FROM python:3.11-slim-bookworm

ARG TARGETARCH
ARG TARGETVARIANT
# 32-bit Raspberry Pi (linux/arm/v7): numpy, scipy and osqp come as piwheels' builds for
# Debian bookworm / Python 3.11 instead of being compiled.
RUN if [ "$TARGETARCH$TARGETVARIANT" = "armv7" ]; then \
      printf '[global]\nextra-index-url=https://www.piwheels.org/simple\n' > /etc/pip.conf; \
    fi

WORKDIR /app
COPY pyproject.toml README.md /app/
COPY rov_companion /app/rov_companion
COPY sitl /app/sitl
RUN pip install --no-cache-dir '/app[web]' && rm -rf /root/.cache

# Defaults put into the persisted /config folder on the first start (blueos/start.sh).
COPY blueos/start.sh /app/blueos/start.sh
COPY blueos/defaults/service.yaml /app/blueos/defaults/
COPY configs/vehicles/bluerov2.yaml /app/blueos/defaults/vehicle.yaml

LABEL version="0.1.0"
LABEL permissions='\
{\
  "HostConfig": {\
    "Binds": ["/usr/blueos/extensions/rov-companion:/config"],\
    "NetworkMode": "host",\
    "Memory": 536870912,\
    "CapAdd": ["SYS_NICE"],\
    "RestartPolicy": {"Name": "unless-stopped"}\
  }\
}'
LABEL authors='[{"name": "rov-companion maintainers", "email": "maintainers@rov-companion.org"}]'
LABEL company='{"about": "Trajectory tracking for the BlueROV2 (DOBMPC)", "name": "rov-companion", "email": "maintainers@rov-companion.org"}'
LABEL type="device-integration"
LABEL tags='["autopilot", "control", "trajectory-tracking", "mpc", "bluerov2", "ardusub"]'
LABEL readme="https://raw.githubusercontent.com/rov-companion/rov-companion/v{tag}/README.md"
LABEL links='{"website": "https://github.com/rov-companion/rov-companion", "support": "https://github.com/rov-companion/rov-companion/issues", "documentation": "https://github.com/rov-companion/rov-companion#install-on-blueos"}'
LABEL requirements="core >= 1.1"

# Logs: JSON lines on stderr (BlueOS shows the container's log); the per-step CSV and the
# configuration in /config, the host's /usr/blueos/extensions/rov-companion.
CMD ["/app/blueos/start.sh"]
