# One image for every RSDS service; compose.yaml picks the command.
FROM python:3.11-slim
WORKDIR /app
ENV PYTHONUNBUFFERED=1 MPLBACKEND=Agg
COPY pyproject.toml README.md ./
COPY models ./models
COPY skills ./skills
COPY sim ./sim
COPY services ./services
COPY clients ./clients
COPY protocol ./protocol
COPY realtime ./realtime
COPY apps ./apps
RUN pip install --no-cache-dir . && python -m models.fast
CMD ["rsds", "--help"]
