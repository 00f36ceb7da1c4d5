# Image for every AEMOT service: docker build -f deploy/Dockerfile -t aemot .
FROM python:3.11-slim
WORKDIR /opt/aemot
COPY pyproject.toml README.md ./
COPY aemot_core ./aemot_core
COPY schemas ./schemas
COPY services ./services
RUN pip install --no-cache-dir . && useradd -r aemot
USER aemot
ENV MALLOC_MMAP_THRESHOLD_=16777216 MALLOC_TRIM_THRESHOLD_=67108864
ENTRYPOINT ["aemot"]
