//! A client connection's socket as the HTTP layer sees it: reads and writes mark the
//! connection active (for the idle timeout), and the protocol layer's own error answers
//! (hyper's 400 / 414 / 431 with an empty body, written when a request head cannot be parsed)
//! are replaced by the service's error JSON; a connection whose headers did not arrive in time
//! gets a 408 JSON answer as it closes.

use std::io;
use std::pin::Pin;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::task::{ready, Context, Poll};

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::TcpStream;

use super::registry::ConnShared;
use crate::api::ErrorJson;

/// The socket of one connection.
pub struct TrackedIo {
    stream: TcpStream,
    shared: Arc<ConnShared>,
    /// A replacement answer still to be written, and how much of it is written.
    pending: Option<(Vec<u8>, usize)>,
    /// Milliseconds of the header timeout, for the 408 message.
    header_timeout_ms: u128,
}

impl TrackedIo {
    /// Wraps an accepted stream.
    pub fn new(stream: TcpStream, shared: Arc<ConnShared>, header_timeout_ms: u128) -> Self {
        Self { stream, shared, pending: None, header_timeout_ms }
    }

    fn poll_pending(&mut self, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        while let Some((bytes, written)) = &mut self.pending {
            let n = ready!(Pin::new(&mut self.stream).poll_write(cx, &bytes[*written..]))?;
            if n == 0 {
                return Poll::Ready(Err(io::ErrorKind::WriteZero.into()));
            }
            *written += n;
            if *written == bytes.len() {
                self.pending = None;
            }
        }
        Poll::Ready(Ok(()))
    }
}

/// A raw HTTP/1.1 answer with the error JSON, closing the connection.
pub fn error_answer(
    status: u16,
    code: &'static str,
    message: String,
    retry_after_s: Option<u64>,
) -> Vec<u8> {
    let body = serde_json::to_string(&ErrorJson::new(code, message)).unwrap_or_default();
    let reason = axum::http::StatusCode::from_u16(status)
        .ok()
        .and_then(|s| s.canonical_reason())
        .unwrap_or("Error");
    let retry = retry_after_s.map_or(String::new(), |s| format!("retry-after: {s}\r\n"));
    format!(
        "HTTP/1.1 {status} {reason}\r\ncontent-type: application/json\r\ncontent-length: {}\r\n\
         connection: close\r\n{retry}x-content-type-options: nosniff\r\nreferrer-policy: no-referrer\r\n\
         content-security-policy: frame-ancestors 'none'\r\n\r\n{body}",
        body.len()
    )
    .into_bytes()
}

/// The service's answer in place of the protocol layer's empty one, if `head` is one: a whole
/// head only (`HTTP/1.1 400|414|431`, `connection: close`, `content-length: 0`) and none of
/// the headers every answer of the service carries.
pub fn replace_protocol_answer(head: &[u8]) -> Option<Vec<u8>> {
    let text = std::str::from_utf8(head).ok()?;
    let status: u16 = text.strip_prefix("HTTP/1.1 ")?.get(..3)?.parse().ok()?;
    let lower = text.to_ascii_lowercase();
    let protocol_made = text.ends_with("\r\n\r\n")
        && lower.contains("\r\nconnection: close\r\n")
        && lower.contains("\r\ncontent-length: 0\r\n")
        && !lower.contains("x-content-type-options");
    if !protocol_made {
        return None;
    }
    let (code, message) = match status {
        400 => (
            "malformed_request",
            "the request is not valid HTTP/1.1: check the request line (no raw spaces, quotes or \
             angle brackets in the path), the header syntax and a single valid Content-Length",
        ),
        414 => ("uri_too_long", "the request target (path and query) is too long"),
        431 => (
            "headers_too_large",
            "the request headers are too large or too many (at most 100 headers)",
        ),
        _ => return None,
    };
    Some(error_answer(status, code, message.into(), None))
}

impl AsyncRead for TrackedIo {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        ready!(Pin::new(&mut self.stream).poll_read(cx, buf))?;
        if buf.filled().len() > before {
            self.shared.touch();
        }
        Poll::Ready(Ok(()))
    }
}

impl AsyncWrite for TrackedIo {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        ready!(self.poll_pending(cx))?;
        if let Some(answer) = replace_protocol_answer(buf) {
            self.pending = Some((answer, 0));
            // The replacement goes out now or on the next write, flush or shutdown.
            let _ = self.poll_pending(cx)?;
            return Poll::Ready(Ok(buf.len()));
        }
        let n = ready!(Pin::new(&mut self.stream).poll_write(cx, buf))?;
        self.shared.touch();
        Poll::Ready(Ok(n))
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        ready!(self.poll_pending(cx))?;
        Pin::new(&mut self.stream).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        ready!(self.poll_pending(cx))?;
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }

    // Whole heads in one write, so that a protocol answer can be recognised.
    fn is_write_vectored(&self) -> bool {
        false
    }
}

impl Drop for TrackedIo {
    fn drop(&mut self) {
        if self.shared.header_timed_out.load(Ordering::Acquire) {
            let answer = error_answer(
                408,
                "header_timeout",
                format!("the request headers did not arrive within {} ms", self.header_timeout_ms),
                None,
            );
            // Best effort and never blocking: the socket's buffer is empty while a client
            // dawdles over its headers.
            let _ = self.stream.try_write(&answer);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_protocol_layers_empty_answers_become_error_json() {
        let hyper_431 = b"HTTP/1.1 431 Request Header Fields Too Large\r\nconnection: close\r\ncontent-length: 0\r\ndate: Tue, 15 Dec 2026 04:55:22 GMT\r\n\r\n";
        let answer = String::from_utf8(replace_protocol_answer(hyper_431).unwrap()).unwrap();
        assert!(answer.starts_with("HTTP/1.1 431 Request Header Fields Too Large\r\n"));
        let (head, body) = answer.split_once("\r\n\r\n").unwrap();
        assert!(
            head.contains("content-type: application/json") && head.contains("connection: close")
        );
        assert!(head.contains(&format!("content-length: {}", body.len())));
        let json: serde_json::Value = serde_json::from_str(body).unwrap();
        assert_eq!(json["error"]["code"], "headers_too_large");
        let bad = b"HTTP/1.1 400 Bad Request\r\nconnection: close\r\ncontent-length: 0\r\ndate: x\r\n\r\n";
        assert!(String::from_utf8(replace_protocol_answer(bad).unwrap())
            .unwrap()
            .contains("malformed_request"));
        let long = b"HTTP/1.1 414 URI Too Long\r\nconnection: close\r\ncontent-length: 0\r\ndate: x\r\n\r\n";
        assert!(String::from_utf8(replace_protocol_answer(long).unwrap())
            .unwrap()
            .contains("uri_too_long"));
    }

    #[test]
    fn the_services_own_answers_and_bodies_pass_through() {
        let ours = b"HTTP/1.1 400 Bad Request\r\nconnection: close\r\ncontent-length: 0\r\nx-content-type-options: nosniff\r\n\r\n";
        assert!(replace_protocol_answer(ours).is_none());
        let ok = b"HTTP/1.1 200 OK\r\nconnection: close\r\ncontent-length: 0\r\n\r\n";
        assert!(replace_protocol_answer(ok).is_none());
        assert!(replace_protocol_answer(b"{\"grasps\": []}").is_none());
        assert!(replace_protocol_answer(&[0xff, 0xd8, 0xff]).is_none());
        let partial = b"HTTP/1.1 400 Bad Request\r\nconnection: close\r\ncontent-length: 0\r\n";
        assert!(replace_protocol_answer(partial).is_none());
    }
}
