//! The request head of `btf web`'s HTTP/1.1 server, parsed from untrusted bytes: the
//! request line, the header fields, the `Range` the page asks for and the `Host` it names.
//! Std only and self-contained, so the fuzz target includes this very file.

/// The longest request head read (request line and header fields); longer is answered 431.
pub const HEAD_LIMIT: usize = 16 * 1024;

/// The most header fields a request may carry (a browser sends about 20).
pub const MAX_FIELDS: usize = 100;

/// A parsed request head.
#[derive(Debug, PartialEq, Eq)]
pub struct Head {
    /// `GET`, `HEAD`, ...
    pub method: String,
    /// The request target as sent (`/viewer.js?x=1`).
    pub target: String,
    /// Header fields in order: (name as sent, value trimmed).
    pub fields: Vec<(String, String)>,
}

/// Why a request head is refused, with the status it is answered with.
#[derive(Debug, PartialEq, Eq)]
pub enum HeadError {
    /// Longer than [`HEAD_LIMIT`] (431 Request Header Fields Too Large).
    TooLarge,
    /// Bytes that are not UTF-8 (400).
    NotUtf8,
    /// Not an HTTP/1.x request head (400), with what is wrong.
    Malformed(&'static str),
}

impl HeadError {
    /// The status line's code and reason.
    pub fn status(&self) -> &'static str {
        match self {
            Self::TooLarge => "431 Request Header Fields Too Large",
            Self::NotUtf8 | Self::Malformed(_) => "400 Bad Request",
        }
    }

    /// The body that explains it.
    pub fn message(&self) -> String {
        match self {
            Self::TooLarge => format!("the request head is longer than {HEAD_LIMIT} bytes\n"),
            Self::NotUtf8 => "the request head is not UTF-8\n".into(),
            Self::Malformed(what) => format!("malformed request: {what}\n"),
        }
    }
}

/// Where the head in `buf` ends (just past its empty line), if it has ended.
pub fn head_end(buf: &[u8]) -> Option<usize> {
    let crlf = buf.windows(4).position(|w| w == b"\r\n\r\n").map(|i| i + 4);
    let lf = buf.windows(2).position(|w| w == b"\n\n").map(|i| i + 2);
    match (crlf, lf) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

/// Parses a complete head (up to and including its empty line).
pub fn parse_head(bytes: &[u8]) -> Result<Head, HeadError> {
    if bytes.len() > HEAD_LIMIT {
        return Err(HeadError::TooLarge);
    }
    let text = std::str::from_utf8(bytes).map_err(|_| HeadError::NotUtf8)?;
    let mut lines = text.split('\n').map(|l| l.strip_suffix('\r').unwrap_or(l));
    let request = lines.next().unwrap_or("");
    let mut parts = request.split(' ');
    let (Some(method), Some(target), Some(version), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return Err(HeadError::Malformed(
            "the request line is not METHOD TARGET VERSION",
        ));
    };
    if method.is_empty() || !method.bytes().all(|b| b.is_ascii_uppercase()) {
        return Err(HeadError::Malformed(
            "the method is not a token of capital letters",
        ));
    }
    if !target.starts_with('/') || target.bytes().any(|b| b.is_ascii_control()) {
        return Err(HeadError::Malformed(
            "the target is not a path starting with /",
        ));
    }
    if !matches!(version, "HTTP/1.0" | "HTTP/1.1") {
        return Err(HeadError::Malformed(
            "the version is not HTTP/1.0 or HTTP/1.1",
        ));
    }
    let mut fields = Vec::new();
    for line in lines {
        if line.is_empty() {
            break;
        }
        let Some((name, value)) = line.split_once(':') else {
            return Err(HeadError::Malformed("a header line has no ':'"));
        };
        if name.is_empty()
            || name
                .bytes()
                .any(|b| b.is_ascii_whitespace() || b.is_ascii_control())
        {
            return Err(HeadError::Malformed(
                "a header name is empty or holds white space",
            ));
        }
        if fields.len() == MAX_FIELDS {
            return Err(HeadError::TooLarge);
        }
        fields.push((name.to_string(), value.trim().to_string()));
    }
    Ok(Head {
        method: method.to_string(),
        target: target.to_string(),
        fields,
    })
}

impl Head {
    /// The value of the one field `name` (case-insensitive); `Err` when it is sent twice.
    pub fn field(&self, name: &str) -> Result<Option<&str>, HeadError> {
        let mut found = self
            .fields
            .iter()
            .filter(|(n, _)| n.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str());
        let first = found.next();
        if found.next().is_some() {
            return Err(HeadError::Malformed(
                "a header field that must be single is repeated",
            ));
        }
        Ok(first)
    }

    /// The target's path without `?query`, `#fragment` and the leading `/`.
    pub fn path(&self) -> &str {
        self.target
            .split(['?', '#'])
            .next()
            .unwrap_or("")
            .trim_start_matches('/')
    }
}

/// Whether a `Host` value names this machine's loopback interface: `localhost`, an address
/// in 127.0.0.0/8 or `[::1]`, with or without a port. A page on another site that a DNS
/// rebinding points at 127.0.0.1 sends its own host name, which is refused.
pub fn is_loopback_host(host: &str) -> bool {
    let name = if let Some(rest) = host.strip_prefix('[') {
        match rest.split_once(']') {
            Some((ip, "")) => ip,
            Some((ip, port)) if port.strip_prefix(':').is_some_and(valid_port) => ip,
            _ => return false,
        }
    } else {
        match host.rsplit_once(':') {
            Some((name, port)) if valid_port(port) => name,
            Some(_) => return false,
            None => host,
        }
    };
    if name.eq_ignore_ascii_case("localhost") {
        return true;
    }
    name.parse::<std::net::IpAddr>()
        .is_ok_and(|ip| ip.is_loopback())
}

/// A port number: 1 to 5 digits that fit 16 bits.
fn valid_port(port: &str) -> bool {
    !port.is_empty() && port.bytes().all(|b| b.is_ascii_digit()) && port.parse::<u16>().is_ok()
}

/// A byte range of a resource of `len` bytes asked for by a `Range` header.
#[derive(Debug, PartialEq, Eq)]
pub enum Range {
    /// The whole resource (no header, or one this server does not split, such as several
    /// ranges: RFC 9110 lets a server answer those with the whole resource).
    Whole,
    /// Bytes `start..end` (end exclusive).
    Part(u64, u64),
    /// Nothing of it can be served (416).
    Unsatisfiable,
}

/// Parses `bytes=A-B`, `bytes=A-` and `bytes=-N` against a resource of `len` bytes.
pub fn parse_range(header: Option<&str>, len: u64) -> Range {
    let Some(spec) = header.and_then(|h| h.trim().strip_prefix("bytes=")) else {
        return Range::Whole;
    };
    if spec.contains(',') {
        return Range::Whole;
    }
    let Some((a, b)) = spec.split_once('-') else {
        return Range::Unsatisfiable;
    };
    let (a, b) = (a.trim(), b.trim());
    let parsed = if a.is_empty() {
        // The last N bytes.
        b.parse::<u64>()
            .ok()
            .filter(|&n| n > 0)
            .map(|n| (len.saturating_sub(n), len))
    } else {
        a.parse::<u64>().ok().and_then(|start| {
            if b.is_empty() {
                Some((start, len))
            } else {
                b.parse::<u64>()
                    .ok()
                    .filter(|&end| end >= start)
                    .map(|end| (start, end.saturating_add(1).min(len)))
            }
        })
    };
    match parsed {
        Some((start, end)) if start < len && start < end => Range::Part(start, end),
        _ => Range::Unsatisfiable,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_parse_as_rfc_9110_says() {
        assert_eq!(parse_range(None, 100), Range::Whole);
        assert_eq!(parse_range(Some("bytes=0-9"), 100), Range::Part(0, 10));
        assert_eq!(parse_range(Some("bytes=90-"), 100), Range::Part(90, 100));
        assert_eq!(parse_range(Some("bytes=-10"), 100), Range::Part(90, 100));
        assert_eq!(parse_range(Some("bytes=95-200"), 100), Range::Part(95, 100));
        assert_eq!(parse_range(Some("bytes=0-1,5-6"), 100), Range::Whole);
        assert_eq!(parse_range(Some("bytes=100-"), 100), Range::Unsatisfiable);
        assert_eq!(parse_range(Some("bytes=9-3"), 100), Range::Unsatisfiable);
        assert_eq!(parse_range(Some("bytes=x-3"), 100), Range::Unsatisfiable);
        assert_eq!(parse_range(Some("bytes=-0"), 100), Range::Unsatisfiable);
        assert_eq!(parse_range(Some("items=0-3"), 100), Range::Whole);
        assert_eq!(
            parse_range(Some("bytes=18446744073709551615-18446744073709551615"), 100),
            Range::Unsatisfiable
        );
    }

    #[test]
    fn heads_parse_and_bad_ones_name_their_status() {
        let h = parse_head(
            b"GET /m.material?x HTTP/1.1\r\nHost: 127.0.0.1:8080\r\nRange:  bytes=0-9 \r\n\r\n",
        )
        .unwrap();
        assert_eq!((h.method.as_str(), h.path()), ("GET", "m.material"));
        assert_eq!(h.field("range").unwrap(), Some("bytes=0-9"));
        assert_eq!(h.field("HOST").unwrap(), Some("127.0.0.1:8080"));
        assert_eq!(
            parse_head(b"GET / HTTP/1.1\r\nX: \xff\r\n\r\n"),
            Err(HeadError::NotUtf8)
        );
        assert_eq!(
            parse_head(&vec![b'a'; HEAD_LIMIT + 1]),
            Err(HeadError::TooLarge)
        );
        for bad in [
            &b"GET /\r\n\r\n"[..],
            b"GET / HTTP/2\r\n\r\n",
            b"get / HTTP/1.1\r\n\r\n",
            b"GET x HTTP/1.1\r\n\r\n",
            b"GET / HTTP/1.1\r\nno colon\r\n\r\n",
            b"GET / HTTP/1.1\r\n : v\r\n\r\n",
        ] {
            let e = parse_head(bad).unwrap_err();
            assert_eq!(e.status(), "400 Bad Request", "{bad:?}");
        }
        let twice = parse_head(b"GET / HTTP/1.1\r\nHost: a\r\nhost: b\r\n\r\n").unwrap();
        assert!(twice.field("host").is_err());
        assert_eq!(head_end(b"GET / HTTP/1.1\r\n\r\nbody"), Some(18));
        assert_eq!(head_end(b"GET / HTTP/1.1\r\nHost: a\r\n"), None);
    }

    #[test]
    fn only_loopback_hosts_pass_the_loopback_check() {
        for ok in [
            "127.0.0.1",
            "127.0.0.1:8080",
            "localhost",
            "LOCALHOST:1",
            "[::1]",
            "[::1]:80",
            "127.1.2.3:9",
        ] {
            assert!(is_loopback_host(ok), "{ok}");
        }
        for bad in [
            "",
            "evil.example",
            "evil.example:8080",
            "10.0.0.1",
            "127.0.0.1.evil.example",
            "[::1",
            "[::1]80",
            "localhost:",
            "localhost:99999",
            "[::2]:80",
            "127.0.0.1:x",
        ] {
            assert!(!is_loopback_host(bad), "{bad}");
        }
    }
}
