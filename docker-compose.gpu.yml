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
      COLLOIDNAV_DEVICE: ${LEARNER_DEVICE:-cuda}  # `colloidnav learner --device`
      OMP_NUM_THREADS: ${OMP_NUM_THREADS:-4}
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: ${LEARNER_GPUS:-1}
              capabilities: [gpu]
