//! The MCP server over streamable HTTP: loopback only, and every request must carry
//! `Authorization: Bearer <token>` (compared in constant time). rmcp's
//! `StreamableHttpService` speaks the protocol; hyper serves it.

use std::convert::Infallible;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;

use bytes::Bytes;
use http_body_util::{BodyExt, Full, combinators::BoxBody};
use hyper::{Request, Response, StatusCode};
use hyper_util::rt::TokioIo;
use rmcp::transport::streamable_http_server::session::local::LocalSessionManager;
use rmcp::transport::streamable_http_server::{StreamableHttpServerConfig, StreamableHttpService};

use super::SupervisorServer;

/// The path the MCP endpoint is served at.
pub const ENDPOINT: &str = "/mcp";

/// True when `header` is exactly `Bearer <token>`, compared without an early exit.
fn authorized(header: Option<&hyper::header::HeaderValue>, token: &str) -> bool {
    let Some(value) = header.and_then(|h| h.to_str().ok()) else {
        return false;
    };
    let Some(given) = value.strip_prefix("Bearer ") else {
        return false;
    };
    let (a, b) = (given.as_bytes(), token.as_bytes());
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

fn refuse(status: StatusCode, why: &'static str) -> Response<BoxBody<Bytes, Infallible>> {
    let mut response = Response::new(Full::new(Bytes::from_static(why.as_bytes())).boxed());
    *response.status_mut() = status;
    if status == StatusCode::UNAUTHORIZED {
        response.headers_mut().insert("WWW-Authenticate", hyper::header::HeaderValue::from_static("Bearer"));
    }
    response
}

/// Serves `server` at `http://ADDR/mcp` until the process ends. `addr` must be a loopback
/// address; `token_file` holds the bearer token (one line, readable by its owner only).
/// Prints the bound address on stderr (port 0 picks a free one).
pub fn serve(server: SupervisorServer, addr: SocketAddr, token_file: &Path) -> anyhow::Result<()> {
    anyhow::ensure!(
        addr.ip().is_loopback(),
        "--http {addr}: the supervisor's HTTP transport binds to loopback only (reach it from \
         elsewhere through an SSH tunnel)"
    );
    let token = policy_bridge::openpi::api_key(Some(token_file))?
        .ok_or_else(|| anyhow::anyhow!("--token-file {}: no token", token_file.display()))?;
    let token: Arc<str> = token.into();
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    rt.block_on(async move {
        let service = StreamableHttpService::new(
            move || Ok(server.clone()),
            Arc::new(LocalSessionManager::default()),
            StreamableHttpServerConfig::default(),
        );
        let listener = tokio::net::TcpListener::bind(addr).await?;
        eprintln!("supervisor: MCP over streamable HTTP at http://{}{ENDPOINT}", listener.local_addr()?);
        loop {
            let (stream, _) = listener.accept().await?;
            let (service, token) = (service.clone(), token.clone());
            tokio::spawn(async move {
                let handler = hyper::service::service_fn(move |req: Request<hyper::body::Incoming>| {
                    let (service, token) = (service.clone(), token.clone());
                    async move {
                        if !authorized(req.headers().get(hyper::header::AUTHORIZATION), &token) {
                            return Ok::<_, Infallible>(refuse(StatusCode::UNAUTHORIZED, "a bearer token is required"));
                        }
                        if req.uri().path() != ENDPOINT {
                            return Ok(refuse(StatusCode::NOT_FOUND, "the MCP endpoint is /mcp"));
                        }
                        Ok(service.handle(req).await)
                    }
                });
                // A client that goes away ends its connection; nothing to report.
                let _ =
                    hyper::server::conn::http1::Builder::new().serve_connection(TokioIo::new(stream), handler).await;
            });
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_exact_bearer_token_is_authorized() {
        let h = |s: &'static str| hyper::header::HeaderValue::from_static(s);
        assert!(authorized(Some(&h("Bearer s3cret")), "s3cret"));
        for bad in ["Bearer s3cre", "Bearer s3cret2", "bearer s3cret", "Basic s3cret", "s3cret"] {
            assert!(!authorized(Some(&h(bad)), "s3cret"), "{bad}");
        }
        assert!(!authorized(None, "s3cret"));
    }
}
