# Multi-stage build of the xrcal server and the web client.
#   docker build -t xrcal .
#   docker run -p 8080:8080 -v xrcal-data:/data xrcal
# It serves on 0.0.0.0:8080 with its data (SQLite, blobs) under /data; any `xrcal` command
# line replaces the default `serve`.
FROM rust:1.95-bookworm AS build
WORKDIR /src
RUN rustup target add wasm32-unknown-unknown \
 && cargo install wasm-bindgen-cli --version 0.2.130
COPY . .
RUN cargo xtask build-web \
 && cargo build --release -p xrcal-server \
 && strip target/release/xrcal

FROM debian:bookworm-slim
RUN apt-get update && apt-get install -y --no-install-recommends ca-certificates \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --home-dir /data xrcal \
 && mkdir -p /data && chown xrcal /data
COPY --from=build /src/target/release/xrcal /usr/local/bin/xrcal
COPY --from=build /src/web /srv/xrcal/web
USER xrcal
WORKDIR /data
VOLUME ["/data"]
ENV XRCAL_WEB_DIR=/srv/xrcal/web \
    XRCAL_LISTEN=0.0.0.0:8080
EXPOSE 8080
HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
    CMD ["xrcal", "health", "--ready"]
ENTRYPOINT ["xrcal"]
CMD ["serve"]
