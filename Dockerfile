# Morphing MILR console: `milr serve` on all interfaces (token required, printed at start).
#   docker build -t milr .
#   docker run --rm -p 8000:8000 milr                                  # emulated robot
#   docker run --rm -p 8000:8000 --device /dev/ttyUSB0 --cap-add SYS_NICE milr \
#       milr serve --host 0.0.0.0 --backend dynamixel --device /dev/ttyUSB0 --config /cfg/robot.toml
# (mount the calibrated robot TOML with -v "$PWD/robot.toml:/cfg/robot.toml:ro"; SYS_NICE lets the gait
# thread run at real-time priority, which Docker's default capabilities refuse)
# Trials are recorded into the volume /data (keep them with -v "$PWD/trials:/data/trials"); a scripted
# trial: docker run --rm -v "$PWD/trials:/data/trials" milr milr trial examples/trials/rolling.toml --out /data/trials
# Live Foxglove: add -p 8765:8765 and --foxglove-port 8765 to the serve command.
# The MuJoCo twin is installed (the sim extra): docker run --rm -p 8000:8000 milr \
#       milr serve --host 0.0.0.0 --backend sim --arena lattice --data-dir /data/trials
# (the cluster extra, Ray, is not: `milr sweep --ray` runs from a machine that has it).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1

WORKDIR /app
COPY pyproject.toml README.md ./
COPY kinematics ./kinematics
COPY hardware ./hardware
COPY server ./server
COPY web ./web
COPY examples ./examples
RUN pip install '.[sim]'
VOLUME /data

EXPOSE 8000
CMD ["milr", "serve", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data/trials"]
