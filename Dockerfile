# chairodom image: the package and its command, nothing else.
FROM python:3.11-slim
WORKDIR /opt/chairodom
COPY pyproject.toml README.md LICENSE ./
COPY chairodom ./chairodom
COPY common ./common
COPY services ./services
RUN pip install --no-cache-dir . && useradd --system --create-home chairodom \
    && mkdir -p /var/lib/chairodom && chown chairodom /var/lib/chairodom
USER chairodom
ENTRYPOINT ["chairodom"]
CMD ["--help"]
