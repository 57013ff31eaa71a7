# GPU learner: the learner gets one NVIDIA GPU and an image with PyPI's CUDA torch build;
# actors, replay and evaluator keep the small CPU image. Needs the NVIDIA Container Toolkit.
#
#   docker compose -f docker-compose.yml -f docker-compose.gpu.yml up -d --scale actor=8
services:
  learner:
    image: ${COLLOIDNAV_GPU_IMAGE:-colloidnav:cuda}
    build:
      args:
        TORCH: cuda
    environment:
      # Later assignments win, so COLLOIDNAV_SET may still override the device.
      COLLOIDNAV_SET: "learner.device=cuda;${COLLOIDNAV_SET:-}"
      OMP_NUM_THREADS: ${OMP_NUM_THREADS:-4}
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: ${LEARNER_GPUS:-1}
              capabilities: [gpu]
