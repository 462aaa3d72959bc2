//! `trigrasp probe`: asks a running service's health endpoint, for container health checks in
//! images without a shell or curl (the `cpu` image is the binary, glibc and the weights).
//!
//! A plain HTTP/1.0 GET over `std::net`, no runtime: it must start and answer within a
//! health check's few seconds even on a loaded node.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::Duration;

/// Where and how long to ask.
#[derive(Debug, Clone)]
pub struct ProbeConfig {
    /// `host:port` of the service (a name is resolved; the first address is asked).
    pub addr: String,
    /// The path asked, e.g. `/health/ready`.
    pub path: String,
    /// Limit for the connection, and again for the write and for each read.
    pub timeout: Duration,
}

/// Why the probe did not see a 200.
#[derive(Debug, thiserror::Error)]
pub enum ProbeError {
    /// The address did not parse or resolve.
    #[error("cannot resolve the probe address {addr:?}: {reason}")]
    Address {
        /// The address as given.
        addr: String,
        /// What went wrong.
        reason: String,
    },
    /// The path is not an absolute path without spaces or line breaks.
    #[error("the probe path {0:?} must start with '/' and hold no spaces or line breaks")]
    Path(String),
    /// Nothing listens there, or it did not answer in time (the cause is the source).
    #[error("no answer from {addr}")]
    Io {
        /// The address asked.
        addr: SocketAddr,
        /// The connection, write or read error.
        source: std::io::Error,
    },
    /// The answer was not HTTP.
    #[error("{addr} did not answer HTTP: {line:?}")]
    NotHttp {
        /// The address asked.
        addr: SocketAddr,
        /// The first line received (shortened).
        line: String,
    },
    /// HTTP, but not 200: the service is up but not ready (503 while loading or draining).
    #[error("{addr}{path} answered {status}: {line}")]
    Status {
        /// The address asked.
        addr: SocketAddr,
        /// The path asked.
        path: String,
        /// The HTTP status.
        status: u16,
        /// The status line.
        line: String,
    },
}

/// Asks `GET path` once; `Ok` with the status line when the answer is 200.
pub fn probe(config: &ProbeConfig) -> Result<String, ProbeError> {
    let path = &config.path;
    if !path.starts_with('/') || path.chars().any(|c| c.is_whitespace() || c.is_control()) {
        return Err(ProbeError::Path(path.clone()));
    }
    let addr = config
        .addr
        .to_socket_addrs()
        .map_err(|e| ProbeError::Address { addr: config.addr.clone(), reason: e.to_string() })?
        .next()
        .ok_or_else(|| ProbeError::Address {
            addr: config.addr.clone(),
            reason: "no address".into(),
        })?;
    let io = |source| ProbeError::Io { addr, source };
    let timeout = config.timeout.max(Duration::from_millis(1));
    let mut stream = TcpStream::connect_timeout(&addr, timeout).map_err(io)?;
    stream.set_read_timeout(Some(timeout)).map_err(io)?;
    stream.set_write_timeout(Some(timeout)).map_err(io)?;
    let request = format!("GET {path} HTTP/1.0\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
    stream.write_all(request.as_bytes()).map_err(io)?;
    // The status line is all that is needed; a short answer may come in several reads.
    let mut head = Vec::new();
    let mut buf = [0u8; 256];
    while !head.contains(&b'\n') && head.len() < 1024 {
        let n = stream.read(&mut buf).map_err(io)?;
        if n == 0 {
            break;
        }
        head.extend_from_slice(&buf[..n]);
    }
    let text = String::from_utf8_lossy(&head);
    let line = text.lines().next().unwrap_or("").trim_end().to_string();
    let mut parts = line.split_whitespace();
    let status = match (parts.next(), parts.next().and_then(|s| s.parse::<u16>().ok())) {
        (Some(version), Some(status)) if version.starts_with("HTTP/") => status,
        _ => {
            let line: String = line.chars().take(80).collect();
            return Err(ProbeError::NotHttp { addr, line });
        }
    };
    if status == 200 {
        Ok(line)
    } else {
        Err(ProbeError::Status { addr, path: path.clone(), status, line })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::TcpListener;
    use std::thread;

    /// A one-shot server that reads the request and sends `answer`; returns its address and
    /// the request it got.
    fn serve_once(answer: &'static [u8]) -> (String, thread::JoinHandle<String>) {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap().to_string();
        let handle = thread::spawn(move || {
            let (mut s, _) = listener.accept().unwrap();
            let mut req = Vec::new();
            let mut buf = [0u8; 512];
            while !req.ends_with(b"\r\n\r\n") {
                let n = s.read(&mut buf).unwrap();
                if n == 0 {
                    break;
                }
                req.extend_from_slice(&buf[..n]);
            }
            // In two pieces: the probe must read on until the line ends.
            let (a, b) = answer.split_at(answer.len().min(5));
            s.write_all(a).unwrap();
            s.flush().unwrap();
            thread::sleep(Duration::from_millis(20));
            s.write_all(b).unwrap();
            String::from_utf8(req).unwrap()
        });
        (addr, handle)
    }

    fn config(addr: &str) -> ProbeConfig {
        ProbeConfig {
            addr: addr.into(),
            path: "/health/ready".into(),
            timeout: Duration::from_secs(5),
        }
    }

    #[test]
    fn ready_is_ok_and_asks_the_path() {
        let (addr, server) = serve_once(b"HTTP/1.1 200 OK\r\ncontent-length: 2\r\n\r\n{}");
        let line = probe(&config(&addr)).unwrap();
        assert_eq!(line, "HTTP/1.1 200 OK");
        assert!(server.join().unwrap().starts_with("GET /health/ready HTTP/1.0\r\n"));
    }

    #[test]
    fn not_ready_is_the_status() {
        let (addr, server) = serve_once(b"HTTP/1.1 503 Service Unavailable\r\n\r\n");
        match probe(&config(&addr)) {
            Err(ProbeError::Status { status: 503, .. }) => {}
            other => panic!("expected a 503, got {other:?}"),
        }
        server.join().unwrap();
    }

    #[test]
    fn not_http_and_nothing_listening_and_bad_input() {
        let (addr, server) = serve_once(b"SSH-2.0-OpenSSH\r\n");
        assert!(matches!(probe(&config(&addr)), Err(ProbeError::NotHttp { .. })));
        server.join().unwrap();
        // A port just freed: nothing listens there.
        let free = TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().to_string();
        assert!(matches!(probe(&config(&free)), Err(ProbeError::Io { .. })));
        assert!(matches!(probe(&config("not an address")), Err(ProbeError::Address { .. })));
        let mut bad = config(&free);
        bad.path = "/health ready".into();
        assert!(matches!(probe(&bad), Err(ProbeError::Path(_))));
    }
}
