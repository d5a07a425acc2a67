# One shapeservo cell as six containers, laid out as on three lab machines: the camera
# side, the GPU side and the robot side each have a network of their own, and the router
# is the only container on more than one, so every message between sides crosses it. As in
# the lab guide, the router belongs to the robot side (the robot PC): restarting the
# predictors or the camera (phases 2 and 7) leaves the planner's path to the robot intact.
#
#   camera-net: router, camera        gpu-net: router, predictor, predictor-b
#   robot-net:  router, robot, planner
#   operator-net: router only, with its port published on this machine's loopback for
#                 the operator (`shapeservo ... -e tcp/127.0.0.1:$SHAPESERVO_ROUTER_PORT`)
#
# The router runs deploy/zenoh/router-acl.json5: every node logs in with its role, and
# only the planner's login may put commands. The images are built locally by
# build-images.sh (no registry); scenario.sh writes what run/ holds (logins, the sim
# scenario, the model packages) and runs the fault phases. To use it by hand:
#
#   deploy/compose/scenario.sh --keep      # build, start, run the phases, leave it up
#   docker-compose -f deploy/compose/docker-compose.yml -p shapeservo logs -f planner
version: "2.4"

x-node: &node
  image: shapeservo-node:${SHAPESERVO_IMAGE_TAG:-local}
  init: true
  restart: "no"
  environment: &node-env
    SHAPESERVO_MODE: client
    SHAPESERVO_CONNECT: tcp/router:7447
    SHAPESERVO_NO_MULTICAST_SCOUTING: "true"
    SHAPESERVO_CELL: compose
    RUST_LOG: ${RUST_LOG:-info}
  volumes:
    - ./run/shared:/run/shapeservo:ro

services:
  router:
    <<: *node
    command: ["shapeservo", "router", "--config", "/etc/shapeservo/router-acl.json5"]
    working_dir: /
    environment:
      RUST_LOG: ${RUST_LOG:-info}
    volumes:
      - ${SHAPESERVO_ROUTER_CONFIG:-../zenoh/router-acl.json5}:/etc/shapeservo/router-acl.json5:ro
      # router-acl.json5 names its dictionary relative to the working directory.
      - ./run/security/users.txt:/deploy/security/users.txt:ro
    networks: [camera-net, gpu-net, robot-net, operator-net]
    ports:
      - "127.0.0.1:${SHAPESERVO_ROUTER_PORT:-17447}:7447"

  robot:
    <<: *node
    command: ["edge-robot", "--node-config", "/etc/shapeservo/robot.json", "--scenario", "/run/shapeservo/cable.json"]
    env_file: [./run/security/robot.compose.env]
    volumes:
      - ./run/shared:/run/shapeservo:ro
      - ${SHAPESERVO_ROBOT_CONFIG:-../../edge-robot/config/edge-robot.node.sim.json}:/etc/shapeservo/robot.json:ro
    networks: [robot-net]

  camera:
    <<: *node
    command: ["edge-camera", "--source", "remote-sim", "--camera", "camera", "--scenario", "/run/shapeservo/cable.json"]
    env_file: [./run/security/camera.compose.env]
    networks: [camera-net]

  planner:
    <<: *node
    command: ["planner", "--planner-config", "/etc/shapeservo/planner.json", "--run-log", "/var/log/shapeservo/planner.jsonl"]
    env_file: [./run/security/planner.compose.env]
    volumes:
      - ${SHAPESERVO_PLANNER_CONFIG:-./config/planner.json}:/etc/shapeservo/planner.json:ro
      - ./run/logs:/var/log/shapeservo
    networks: [robot-net]

  predictor:
    <<: *node
    image: shapeservo-predictor:${SHAPESERVO_IMAGE_TAG:-local}
    command: ["gpu-predictor", "--model", "/run/shapeservo/models/v1.spn", "--cells", "compose",
              "--predictor-id", "gpu0", "--node-id", "gpu-predictor-a"]
    env_file: [./run/security/predictor.compose.env]
    environment:
      <<: *node-env
      # libtorch would otherwise spin a thread per core of the host.
      OMP_NUM_THREADS: "1"
    networks: [gpu-net]

  # A second predictor for the same cell, as on a second GPU server: the camera takes
  # whichever prediction for a frame arrives first, so either may fail.
  predictor-b:
    <<: *node
    image: shapeservo-predictor:${SHAPESERVO_IMAGE_TAG:-local}
    command: ["gpu-predictor", "--model", "/run/shapeservo/models/v1.spn", "--cells", "${SHAPESERVO_SECOND_PREDICTOR_CELLS:-compose}",
              "--predictor-id", "gpu1", "--node-id", "gpu-predictor-b"]
    env_file: [./run/security/predictor.compose.env]
    environment:
      <<: *node-env
      OMP_NUM_THREADS: "1"
    networks: [gpu-net]

networks:
  camera-net:
    internal: true
  gpu-net:
    internal: true
  robot-net:
    internal: true
  operator-net: {}
