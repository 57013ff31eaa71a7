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
      # More CPU threads than on a CPU-only machine: batch assembly and the optimiser's
      # host-side work (`colloidnav learner --torch-threads`, and OpenMP alike).
      COLLOIDNAV_TORCH_THREADS: ${LEARNER_THREADS:-4}
      OMP_NUM_THREADS: ${LEARNER_THREADS:-4}
    deploy:
      resources:
        limits: {cpus: "${LEARNER_CPUS:-4}", memory: "${LEARNER_MEMORY:-8g}"}
        reservations:
          devices:
            - driver: nvidia
              count: ${LEARNER_GPUS:-1}
              capabilities: [gpu]
