//! Hostile use of the readers and writers added since the first release
//! (docs/robustness.md, "Hostile use"): `btf web --out` into the material's own folder,
//! the web server against idle, slow, oversized, malformed and rebinding requests and
//! under a bounded load, and height maps whose headers claim far more than the manifest
//! says. Every loop here is bounded in count and in time; the server listens on 127.0.0.1
//! only (one check binds 0.0.0.0 on a free port for an instant, to see the warning).

use crate::common;

use crate::common::{btf, text};
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

// The web tests' scene (a plane, one stroke): the server serves it, the page is not run.
use crate::web::SCENE;

/// A material-sized file of known bytes (the server does not parse what it serves).
fn material(dir: &Path, len: usize) -> (std::path::PathBuf, Vec<u8>) {
    let bytes: Vec<u8> = (0..len as u64)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 7) as u8)
        .collect();
    let path = dir.join("m.material");
    std::fs::write(&path, &bytes).unwrap();
    std::fs::write(
        dir.join("scene.toml"),
        format!("material = \"m.material\"\n{SCENE}"),
    )
    .unwrap();
    (path, bytes)
}

/// `btf web` on a free port of `bind`, killed when dropped.
struct Server {
    child: Child,
    addr: String,
}

impl Server {
    fn start(dir: &Path, bind: &str, head_deadline_ms: u64) -> Self {
        let mut command = Command::new(env!("CARGO_BIN_EXE_btf"));
        command
            .args([
                "web",
                "m.material",
                "--scene",
                "scene.toml",
                "--port",
                "0",
                "--bind",
                bind,
            ])
            .current_dir(dir)
            .env("BTF_WEB_HEAD_DEADLINE_MS", head_deadline_ms.to_string())
            .stderr(Stdio::piped());
        let (child, addr) = common::start_web(command);
        Self { child, addr }
    }

    fn port(&self) -> u16 {
        self.addr.rsplit_once(':').unwrap().1.parse().unwrap()
    }

    /// (threads, resident KiB, peak resident KiB) of the server process now.
    fn usage(&self) -> (usize, u64, u64) {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id())).unwrap();
        let field = |name: &str| -> u64 {
            status
                .lines()
                .find_map(|l| l.strip_prefix(name))
                .and_then(|v| v.split_whitespace().next())
                .and_then(|v| v.parse().ok())
                .unwrap_or(0)
        };
        (field("Threads:") as usize, field("VmRSS:"), field("VmHWM:"))
    }

    fn alive(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Sends `request` on a new connection to 127.0.0.1:`port` and reads the answer (bounded:
/// 20 s). Returns (head, body); an empty head when the server closed without answering.
fn http(port: u16, request: &[u8]) -> (String, Vec<u8>) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    let _ = s.write_all(request);
    read_answer(&mut s)
}

fn read_answer(s: &mut TcpStream) -> (String, Vec<u8>) {
    let mut all = Vec::new();
    let _ = s.read_to_end(&mut all);
    match all.windows(4).position(|w| w == b"\r\n\r\n") {
        Some(split) => (
            String::from_utf8_lossy(&all[..split]).to_string(),
            all[split + 4..].to_vec(),
        ),
        None => (String::new(), all),
    }
}

fn get(port: u16, path: &str, extra: &str) -> (String, Vec<u8>) {
    http(
        port,
        format!("GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n{extra}\r\n").as_bytes(),
    )
}

fn etag(head: &str) -> String {
    head.lines()
        .find_map(|l| l.strip_prefix("ETag: "))
        .unwrap_or_else(|| panic!("no ETag in {head}"))
        .to_string()
}

#[test]
fn web_out_into_the_materials_own_folder_keeps_the_material() {
    let dir = tempfile::tempdir().unwrap();
    let (m, bytes) = material(dir.path(), 5000);
    for out in [dir.path().to_path_buf(), dir.path().join(".")] {
        let o = btf(&[
            "web",
            m.to_str().unwrap(),
            "--scene",
            dir.path().join("scene.toml").to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", text(&o));
        assert!(text(&o).contains("is the material itself"), "{}", text(&o));
        assert_eq!(
            std::fs::read(&m).unwrap(),
            bytes,
            "the material was changed"
        );
    }
    // Into another folder it is copied whole, and nothing is left under a temporary name.
    let site = dir.path().join("site");
    let o = btf(&["web", m.to_str().unwrap(), "--out", site.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(std::fs::read(site.join("m.material")).unwrap(), bytes);
    let left: Vec<_> = std::fs::read_dir(&site)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn the_web_server_answers_hostile_requests_and_serves_one_version() {
    let dir = tempfile::tempdir().unwrap();
    let (m, bytes) = material(dir.path(), 100_000);
    let mut server = Server::start(dir.path(), "127.0.0.1", 1500);
    let port = server.port();

    // HEAD of a missing file: a head, no body.
    let (h, body) = http(
        port,
        format!("HEAD /nothing HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n").as_bytes(),
    );
    assert!(
        h.starts_with("HTTP/1.1 404") && body.is_empty(),
        "{h} / {} bytes",
        body.len()
    );
    // DNS rebinding: a page of another site sends its own Host; none at all is refused too.
    let (h, body) = get(port, "/m.material", "");
    assert!(h.starts_with("HTTP/1.1 200") && body == bytes, "{h}");
    let (h, body) = http(
        port,
        b"GET /m.material HTTP/1.1\r\nHost: evil.example:80\r\n\r\n",
    );
    assert!(h.starts_with("HTTP/1.1 403") && body.len() < 200, "{h}");
    let (h, _) = http(port, b"GET /scene.json HTTP/1.1\r\n\r\n");
    assert!(h.starts_with("HTTP/1.1 403"), "{h}");
    for host in ["localhost", "[::1]:1", "127.0.0.1"] {
        let (h, _) = http(
            port,
            format!("GET / HTTP/1.1\r\nHost: {host}\r\n\r\n").as_bytes(),
        );
        assert!(h.starts_with("HTTP/1.1 200"), "{host}: {h}");
    }
    // A head over 16 KiB, with its Range after the cut: 431, not a cut head served.
    let mut big = format!("GET /m.material HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n").into_bytes();
    for i in 0..400 {
        big.extend_from_slice(format!("X-Pad-{i}: {}\r\n", "a".repeat(40)).as_bytes());
    }
    big.extend_from_slice(b"Range: bytes=0-9\r\n\r\n");
    let (h, _) = http(port, &big);
    assert!(h.starts_with("HTTP/1.1 431"), "{h}");
    // Bytes that are not UTF-8, and heads that are not HTTP: 400 with a reason.
    let (h, body) = http(
        port,
        b"GET /m.material HTTP/1.1\r\nHost: 127.0.0.1\r\nX: \xff\xfe\r\n\r\n",
    );
    assert!(
        h.starts_with("HTTP/1.1 400") && String::from_utf8_lossy(&body).contains("UTF-8"),
        "{h}"
    );
    for bad in [
        &b"\x16\x03\x01\x02\x00\r\n\r\n"[..],
        b"GET\r\n\r\n",
        b"GET / HTTP/9\r\n\r\n",
    ] {
        let (h, _) = http(port, bad);
        assert!(h.starts_with("HTTP/1.1 400"), "{bad:?}: {h}");
    }
    // One byte at a time, slower than the deadline allows in all: 408 at the deadline.
    let started = Instant::now();
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    s.set_nonblocking(false).unwrap();
    let mut answered = String::new();
    for b in b"GET /m.material HTTP/1.1\r\nHost: 127.0.0.1\r\n"
        .iter()
        .take(30)
    {
        if s.write_all(&[*b]).is_err() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
        if started.elapsed() > Duration::from_millis(2500) {
            break;
        }
    }
    answered.push_str(&read_answer(&mut s).0);
    let took = started.elapsed();
    assert!(answered.starts_with("HTTP/1.1 408"), "{answered}");
    assert!(took < Duration::from_secs(6), "held for {took:?}");
    // The validator: If-Range with another version's tag gets the whole file, with this
    // one's the range.
    let (h, _) = get(port, "/m.material", "Range: bytes=0-9\r\n");
    let tag = etag(&h);
    let (h, body) = get(
        port,
        "/m.material",
        &format!("Range: bytes=0-9\r\nIf-Range: {tag}\r\n"),
    );
    assert!(h.starts_with("HTTP/1.1 206") && body == bytes[..10], "{h}");
    let (h, body) = get(
        port,
        "/m.material",
        "Range: bytes=0-9\r\nIf-Range: \"other\"\r\n",
    );
    assert!(h.starts_with("HTTP/1.1 200") && body == bytes, "{h}");
    // The material rebuilt mid-session (renamed over, as every writer here does): the server
    // goes on serving the version it opened, under the same tag.
    let rebuilt = dir.path().join(".m.material.new");
    std::fs::write(&rebuilt, vec![0u8; 50_000]).unwrap();
    std::fs::rename(&rebuilt, &m).unwrap();
    let (h, body) = get(port, "/m.material", "Range: bytes=90000-90009\r\n");
    assert!(
        h.starts_with("HTTP/1.1 206") && body == bytes[90_000..90_010],
        "{h}"
    );
    assert_eq!(etag(&h), tag);
    assert!(server.alive());
}

#[test]
fn listening_beyond_loopback_says_so() {
    let dir = tempfile::tempdir().unwrap();
    material(dir.path(), 100);
    let mut server = Server::start(dir.path(), "0.0.0.0", 1000);
    // Reachable from elsewhere, so any Host is served.
    let (h, _) = http(server.port(), b"GET / HTTP/1.1\r\nHost: some.name\r\n\r\n");
    assert!(h.starts_with("HTTP/1.1 200"), "{h}");
    let _ = server.child.kill();
    let _ = server.child.wait();
    let mut err = String::new();
    server
        .child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(
        err.contains("warning: listening on 0.0.0.0") && err.contains("no authentication"),
        "{err}"
    );
}

/// The most threads the server may run: MAX_CONNECTIONS (64) connection threads, the
/// accepting one, the signal handler and a margin for the runtime's own.
const MAX_SERVER_THREADS: usize = 64 + 6;

#[test]
fn btf_web_under_load_stays_up_bounded_and_serves_correct_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let (_, bytes) = material(dir.path(), 4 << 20);
    let mut server = Server::start(dir.path(), "127.0.0.1", 2000);
    let port = server.port();
    let (threads0, rss0, _) = server.usage();
    let stop_at = Instant::now() + Duration::from_secs(40);
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));

    // The sampler: the server's threads and memory every 20 ms.
    let sampler = {
        let pid = server.child.id();
        let done = done.clone();
        std::thread::spawn(move || {
            let (mut most_threads, mut most_rss) = (0usize, 0u64);
            while !done.load(std::sync::atomic::Ordering::SeqCst) && Instant::now() < stop_at {
                if let Ok(status) = std::fs::read_to_string(format!("/proc/{pid}/status")) {
                    for l in status.lines() {
                        let v = |p: &str| {
                            l.strip_prefix(p)
                                .and_then(|v| v.split_whitespace().next()?.parse::<u64>().ok())
                        };
                        if let Some(t) = v("Threads:") {
                            most_threads = most_threads.max(t as usize);
                        }
                        if let Some(r) = v("VmRSS:") {
                            most_rss = most_rss.max(r);
                        }
                    }
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            (most_threads, most_rss)
        })
    };
    // 300 idle connections, opened at once and held.
    let idle: Vec<TcpStream> = (0..300)
        .filter_map(|_| TcpStream::connect(("127.0.0.1", port)).ok())
        .collect();
    // Slow senders, oversized heads and malformed ranges, 40 of each, on 12 threads.
    let hostile: Vec<_> = (0..12)
        .map(|k| {
            std::thread::spawn(move || {
                let mut answers = Vec::new();
                for i in 0..10 {
                    if Instant::now() > stop_at {
                        break;
                    }
                    let n = k * 10 + i;
                    let (h, _) = match n % 3 {
                        0 => {
                            let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
                            s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
                            for b in b"GET /m.material HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                                .iter()
                                .take(12)
                            {
                                if s.write_all(&[*b]).is_err() {
                                    break;
                                }
                                std::thread::sleep(Duration::from_millis(200));
                            }
                            read_answer(&mut s)
                        }
                        1 => {
                            let mut r =
                                b"GET /m.material HTTP/1.1\r\nHost: 127.0.0.1\r\nX: ".to_vec();
                            r.extend(std::iter::repeat_n(b'a', 40 << 10));
                            http(port, &r)
                        }
                        _ => {
                            let range = [
                                "bytes=zz-",
                                "bytes=-",
                                "bytes=9-2",
                                "bytes=99999999999999999999-",
                                "bytes=0-1,,,",
                                "bytes=--5",
                            ][n % 6];
                            get(port, "/m.material", &format!("Range: {range}\r\n"))
                        }
                    };
                    answers.push(h.split(' ').nth(1).unwrap_or("closed").to_string());
                }
                answers
            })
        })
        .collect();
    // The normal client: 40 ranges of the material, each retried while the server is busy
    // (503, or its connection was closed for a newcomer), every byte checked.
    let (mut reads, mut retries, mut slowest) = (0, 0, Duration::ZERO);
    for i in 0..40usize {
        let start = (i * 104_729) % (bytes.len() - 70_000);
        let end = start + 65_536;
        let began = Instant::now();
        let body = loop {
            assert!(
                Instant::now() < stop_at,
                "the normal client got no answer in time"
            );
            let (h, body) = get(
                port,
                "/m.material",
                &format!("Range: bytes={start}-{}\r\n", end - 1),
            );
            if h.starts_with("HTTP/1.1 206") {
                break body;
            }
            assert!(h.is_empty() || h.starts_with("HTTP/1.1 503"), "{h}");
            retries += 1;
            std::thread::sleep(Duration::from_millis(20));
        };
        assert_eq!(body, bytes[start..end], "range {start}-{end}");
        slowest = slowest.max(began.elapsed());
        reads += 1;
    }
    let answers: Vec<String> = hostile
        .into_iter()
        .flat_map(|t| t.join().unwrap())
        .collect();
    done.store(true, std::sync::atomic::Ordering::SeqCst);
    let (most_threads, most_rss) = sampler.join().unwrap();
    drop(idle);
    assert!(server.alive(), "the server died under load");
    let (h, body) = get(port, "/m.material", "");
    assert!(h.starts_with("HTTP/1.1 200") && body == bytes, "{h}");
    let count = |code: &str| answers.iter().filter(|a| *a == code).count();
    eprintln!(
        "load: 300 idle + {} hostile requests (408: {}, 431: {}, 416: {}, 200: {}, 503: {}, closed: {}); \
         normal client {reads} ranges of 64 KiB correct, {retries} retries, slowest {:.2} s; \
         server threads {threads0} idle, {most_threads} at most (cap {MAX_SERVER_THREADS}); \
         RSS {:.1} MiB idle, {:.1} MiB at most",
        answers.len(),
        count("408"),
        count("431"),
        count("416"),
        count("200"),
        count("503"),
        count("closed"),
        slowest.as_secs_f64(),
        rss0 as f64 / 1024.0,
        most_rss as f64 / 1024.0,
    );
    assert!(most_threads <= MAX_SERVER_THREADS, "{most_threads} threads");
    assert!(most_rss < 128 << 10, "{} KiB resident", most_rss);
    assert!(count("431") > 0 && count("408") + count("closed") > 0);
}

/// 64 clients each asking for the whole material and reading 2 KB of it every 2 s (slow
/// readers, not slow senders: their heads came at once) used to hold every slot for as long
/// as they read, and a browser got 503 all that time. Now, when every slot is taken, the
/// slowest reader (below 1 MiB/s after its first second) is closed for the newcomer.
#[test]
fn slow_readers_of_the_material_never_lock_a_browser_out() {
    let dir = tempfile::tempdir().unwrap();
    // Larger than the socket buffers on both sides, so an answer waits on its reader.
    let (_, bytes) = material(dir.path(), 48 << 20);
    let server = Server::start(dir.path(), "127.0.0.1", 2000);
    let port = server.port();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let readers: Vec<_> = (0..64)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
                s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
                let request = format!("GET /m.material HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n");
                s.write_all(request.as_bytes()).unwrap();
                let mut chunk = [0u8; 2048];
                while !stop.load(std::sync::atomic::Ordering::SeqCst) {
                    if matches!(s.read(&mut chunk), Ok(0) | Err(_)) {
                        break;
                    }
                    std::thread::sleep(Duration::from_secs(2));
                }
            })
        })
        .collect();
    // Every slot taken by a reader past its grace second.
    std::thread::sleep(Duration::from_millis(2500));
    let began = Instant::now();
    let mut tries = 0;
    let answer = loop {
        tries += 1;
        let (h, body) = get(port, "/m.material", "Range: bytes=1000-66535\r\n");
        if h.starts_with("HTTP/1.1 206") {
            break body;
        }
        assert!(h.is_empty() || h.starts_with("HTTP/1.1 503"), "{h}");
        assert!(
            began.elapsed() < Duration::from_secs(5),
            "the browser got no answer in 5 s beside 64 slow readers ({tries} tries: {h:?})"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let waited = began.elapsed();
    assert_eq!(answer, bytes[1000..66536]);
    let (h, _) = get(port, "/index.html", "");
    assert!(h.starts_with("HTTP/1.1 200"), "{h}");
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    for r in readers {
        r.join().unwrap();
    }
    eprintln!(
        "slow readers: a browser answered in {:.2} s ({tries} tries) beside 64 readers of 2 KB \
         every 2 s",
        waited.as_secs_f64()
    );
}

/// A capture manifest (the committed lab example, images not included) with `table` as its
/// `[height_map]`, in `dir`.
fn manifest_with_map(dir: &Path, table: &str) -> std::path::PathBuf {
    let lab = common::root().join("testdata/lab-example");
    std::fs::copy(lab.join("device.toml"), dir.join("device.toml")).unwrap();
    let text = std::fs::read_to_string(lab.join("manifest.toml")).unwrap();
    let path = dir.join("manifest.toml");
    std::fs::write(
        &path,
        text.replace(
            "[provenance]",
            &format!("[height_map]\n{table}\n\n[provenance]"),
        ),
    )
    .unwrap();
    path
}

/// `btf check` of `manifest`: its output and its peak resident memory, MB.
fn check(manifest: &Path) -> (String, f64) {
    let out = Command::new(env!("CARGO_BIN_EXE_btf"))
        .args(["check", manifest.to_str().unwrap()])
        .env("BTF_REPORT_USAGE", "1")
        .output()
        .unwrap();
    let t = text(&out);
    assert!(!out.status.success(), "{t}");
    assert!(
        !t.contains("panicked") && !t.contains("memory allocation"),
        "{t}"
    );
    let rss = t
        .split("peak_rss_mb=")
        .nth(1)
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no usage line in {t}"));
    (t, rss)
}

#[test]
fn hostile_height_maps_are_refused_from_their_header_in_bounded_memory() {
    use exr::prelude::*;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // 8191 x 8191 samples of 8 zero half channels: 2 MB on disk, 2.1 GB decoded.
    let zero = f16::ZERO;
    let channels = SpecificChannels::build()
        .with_channel("A")
        .with_channel("B")
        .with_channel("C")
        .with_channel("D")
        .with_channel("E")
        .with_channel("F")
        .with_channel("G")
        .with_channel("Z")
        .with_pixel_fn(|_| (zero, zero, zero, zero, zero, zero, zero, zero));
    Image::from_layer(Layer::new(
        (8191, 8191),
        LayerAttributes::default(),
        Encoding::SMALL_LOSSLESS,
        channels,
    ))
    .write()
    .to_file(d.join("wide.exr"))
    .unwrap();
    // 600 channels of 64 x 64 (the manifest's size): a small file, far more than a map.
    let list: Vec<AnyChannel<FlatSamples>> = (0..600)
        .map(|i| {
            AnyChannel::new(
                format!("c{i:03}").as_str(),
                FlatSamples::F16(vec![zero; 64 * 64]),
            )
        })
        .collect();
    Image::from_channels((64, 64), AnyChannels::sort(list.into()))
        .write()
        .to_file(d.join("many.exr"))
        .unwrap();
    // A 16000 x 16000 16-bit greyscale PNG of zeros, written row by row (1.5 GB decoded).
    {
        let file = std::io::BufWriter::new(std::fs::File::create(d.join("huge.png")).unwrap());
        let mut enc = png::Encoder::new(file, 16000, 16000);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Sixteen);
        enc.set_compression(png::Compression::Fast);
        let mut w = enc.write_header().unwrap().into_stream_writer().unwrap();
        let row = vec![0u8; 32000];
        for _ in 0..16000 {
            w.write_all(&row).unwrap();
        }
        w.finish().unwrap();
    }
    let sizes: Vec<u64> = ["wide.exr", "many.exr", "huge.png"]
        .iter()
        .map(|f| std::fs::metadata(d.join(f)).unwrap().len())
        .collect();

    let base = dir.path().join("base");
    std::fs::create_dir_all(&base).unwrap();
    let lab = common::root().join("testdata/lab-example");
    std::fs::copy(lab.join("device.toml"), base.join("device.toml")).unwrap();
    std::fs::copy(lab.join("manifest.toml"), base.join("manifest.toml")).unwrap();
    let (_, baseline) = check(&base.join("manifest.toml"));
    let mut report =
        format!("height maps refused (btf check, peak RSS; without a map {baseline:.1} MB):");
    for (name, table, field, says) in [
        (
            "wide.exr",
            "path = \"wide.exr\"\nextent_mm = [30.0, 20.0]\nresolution = [64, 64]",
            "height_map.resolution",
            "8191 x 8191",
        ),
        (
            "many.exr",
            "path = \"many.exr\"\nextent_mm = [30.0, 20.0]\nresolution = [64, 64]",
            "height_map.path",
            "600 channels",
        ),
        (
            "huge.png",
            "path = \"huge.png\"\nextent_mm = [30.0, 20.0]\nresolution = [64, 64]\npng_range_mm = [-2.0, 2.0]",
            "height_map.resolution",
            "16000 x 16000",
        ),
    ] {
        let sub = d.join(name.replace('.', "-"));
        std::fs::create_dir_all(&sub).unwrap();
        std::fs::rename(d.join(name), sub.join(name)).unwrap();
        let (t, rss) = check(&manifest_with_map(&sub, table));
        assert!(
            t.contains(&format!("`{field}`")) && t.contains(says) && t.contains(name),
            "{t}"
        );
        report += &format!(" {name} {rss:.1} MB;");
        assert!(rss < 64.0, "{name}: {rss} MB to refuse");
    }
    eprintln!("{report} files of {sizes:?} bytes");
}

/// Outputs take the process's umask as any Unix tool's do (0644 under 022), so a web server
/// running as another user can serve `btf web --out`'s site and colleagues can read a shared
/// folder; the temporaries they are written through stay private until renamed (btf-core's
/// `io` tests).
#[test]
fn outputs_take_the_umask() {
    use std::os::unix::fs::PermissionsExt;
    let shared = common::shared_material();
    let material = shared.material.to_str().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mode = |p: &std::path::Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
    for (umask, want) in [("022", 0o644), ("027", 0o640), ("077", 0o600)] {
        let site = dir.path().join(format!("site-{umask}"));
        let exr = dir.path().join(format!("decoded-{umask}.exr"));
        let out = std::process::Command::new("sh")
            .args([
                "-c",
                &format!(
                    "umask {umask} && \"$0\" web \"$1\" --out \"$2\" && \
                     \"$0\" decode \"$1\" --view 0,0 --light 0,0 --out \"$3\""
                ),
                env!("CARGO_BIN_EXE_btf"),
                material,
                site.to_str().unwrap(),
                exr.to_str().unwrap(),
            ])
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", text(&out));
        let mut files = vec![exr.clone()];
        for entry in std::fs::read_dir(&site).unwrap() {
            let path = entry.unwrap().path();
            if path.is_file() {
                files.push(path);
            }
        }
        assert!(files.len() > 5, "{files:?}");
        for f in &files {
            assert_eq!(
                mode(f),
                want,
                "umask {umask}: '{}' is {:o}",
                f.display(),
                mode(f)
            );
        }
    }
    // The shared build's outputs, made under this process's umask.
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let line = status.lines().find(|l| l.starts_with("Umask:")).unwrap();
    let umask = u32::from_str_radix(line["Umask:".len()..].trim(), 8).unwrap();
    for f in [&shared.material, &shared.dir.join("along.btf")] {
        assert_eq!(mode(f), 0o666 & !umask, "'{}'", f.display());
    }
}

/// `btf web M --out DIR` under umask 022, served by Python's `http.server` running as
/// `nobody` (as nginx or Apache run as their own user): the page and the material are
/// served. Every output used to be 0600, and such a server answered 404 for each. Needs
/// root (to start the server as another user) and `/usr/bin/python3`; elsewhere the modes
/// alone are checked (`outputs_take_the_umask`), and this says so.
#[test]
fn a_static_site_is_served_by_a_server_running_as_another_user() {
    use std::os::unix::fs::PermissionsExt;
    let python = Path::new("/usr/bin/python3");
    if !rustix::process::geteuid().is_root() || !python.exists() {
        eprintln!(
            "skipped: serving as nobody needs root and /usr/bin/python3 (the modes are \
             checked by outputs_take_the_umask)"
        );
        return;
    }
    let shared = common::shared_material();
    let dir = tempfile::tempdir().unwrap();
    std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
    let site = dir.path().join("site");
    let out = Command::new("sh")
        .args(["-c", "umask 022 && \"$0\" web \"$1\" --out \"$2\""])
        .arg(env!("CARGO_BIN_EXE_btf"))
        .arg(&shared.material)
        .arg(&site)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let mut server = Command::new("setpriv")
        .args(["--reuid=65534", "--regid=65534", "--clear-groups"])
        .arg(python)
        .args([
            "-u",
            "-m",
            "http.server",
            "0",
            "--bind",
            "127.0.0.1",
            "--directory",
        ])
        .arg(&site)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(server.stdout.take().unwrap()),
        &mut line,
    )
    .unwrap();
    // "Serving HTTP on 127.0.0.1 port 45678 (http://127.0.0.1:45678/) ..."
    let port: Option<u16> = line
        .split_whitespace()
        .skip_while(|w| *w != "port")
        .nth(1)
        .and_then(|p| p.parse().ok());
    let served = port.map(|port| {
        let name = shared.material.file_name().unwrap().to_str().unwrap();
        (
            get(port, "/index.html", ""),
            get(port, &format!("/{name}"), ""),
        )
    });
    let _ = server.kill();
    let _ = server.wait();
    let ((page, _), (head, body)) = served.unwrap_or_else(|| panic!("no port in {line:?}"));
    assert!(page.starts_with("HTTP/1.0 200"), "{page}");
    assert!(head.starts_with("HTTP/1.0 200"), "{head}");
    assert!(body == std::fs::read(&shared.material).unwrap());
}

/// Files that are not regular files are refused by name before they are opened (a FIFO
/// blocked merge and `btf recolour`; `/dev/zero` as a DFMF file grew to 4.2 GB), and outputs
/// that would overwrite their input are refused, leaving the input as it was.
#[test]
fn special_files_and_outputs_over_inputs_are_refused() {
    let shared = common::shared_material();
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("pipe.material");
    assert!(
        Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    let fifo_btf = dir.path().join("pipe.btf");
    assert!(
        Command::new("mkfifo")
            .arg(&fifo_btf)
            .status()
            .unwrap()
            .success()
    );
    let s = |p: &Path| p.to_str().unwrap().to_owned();
    // Each with a deadline: on the old code the FIFO cases never returned.
    let refused = |args: &[String], says: &str| {
        let mut child = Command::new(env!("CARGO_BIN_EXE_btf"))
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let start = Instant::now();
        while child.try_wait().unwrap().is_none() {
            if start.elapsed() > Duration::from_secs(30) {
                let _ = child.kill();
                panic!("btf {args:?} hung");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let out = child.wait_with_output().unwrap();
        let t = text(&out);
        assert!(!out.status.success(), "btf {args:?} succeeded:\n{t}");
        assert!(t.contains(says), "btf {args:?}: expected '{says}' in\n{t}");
        assert!(!t.contains("panicked"), "{t}");
    };
    let view = [
        "--view".to_string(),
        "0,0".into(),
        "--light".into(),
        "0,0".into(),
    ];
    for file in ["/dev/zero".to_string(), s(&fifo_btf)] {
        let mut decode = vec!["decode".to_string(), file.clone()];
        decode.extend(view.clone());
        decode.extend(["--out".into(), s(&dir.path().join("x.exr"))]);
        refused(&decode, "not a regular file");
        refused(&["import-ubo".into(), file.clone()], "not a regular file");
    }
    refused(&["recolour".into(), s(&fifo)], "not a regular file");
    refused(&["info".into(), s(&fifo)], "not a regular file");
    // A description whose state names /dev/zero as its DFMF file.
    let config = dir.path().join("zero.toml");
    std::fs::write(
        &config,
        "name = \"zero\"\n[[states]]\nname = \"upright\"\nkind = \"initial\"\ndfmf = \"/dev/zero\"\n",
    )
    .unwrap();
    refused(
        &[
            "merge".into(),
            s(&config),
            "--out".into(),
            s(&dir.path().join("m.material")),
        ],
        "not a regular file",
    );

    // An output that is its own input.
    let copy = dir.path().join("copy.material");
    std::fs::copy(&shared.material, &copy).unwrap();
    let before = std::fs::read(&copy).unwrap();
    let mut decode = vec!["decode".to_string(), s(&copy)];
    decode.extend(view);
    decode.extend(["--out".into(), s(&copy)]);
    refused(&decode, "is the file it decodes");
    assert_eq!(std::fs::read(&copy).unwrap(), before);
    let own = dir.path().join("own.toml");
    std::fs::copy(shared.dir.join("velvet.toml"), &own).unwrap();
    let before = std::fs::read(&own).unwrap();
    refused(
        &[
            "redye".into(),
            s(&own),
            "--fibre-albedo".into(),
            "#203060".into(),
            "--out".into(),
            s(&own),
        ],
        "is the config it reads",
    );
    assert_eq!(std::fs::read(&own).unwrap(), before);
    // A recolour mask of another shape, and a mask without a colour.
    let mask = dir.path().join("wide.png");
    image::GrayImage::from_pixel(32, 8, image::Luma([255]))
        .save(&mask)
        .unwrap();
    let m = s(&shared.material);
    refused(
        &[
            "recolour".into(),
            m.clone(),
            "--to".into(),
            "#1f2a44".into(),
            "--mask".into(),
            s(&mask),
            "--out".into(),
            s(&dir.path().join("r.material")),
        ],
        "expected the material's shape",
    );
    refused(
        &["recolour".into(), m, "--mask".into(), s(&mask)],
        "--mask needs --to",
    );
}

/// Counts that mean nothing are refused when the flags are read, naming the flag.
#[test]
fn zero_parallel_and_zero_bands_are_refused() {
    let config = common::root().join("configs/materials/velvet-default.toml");
    let config = config.to_str().unwrap();
    for (args, flag) in [
        (vec!["build", config, "--parallel", "0"], "--parallel"),
        (vec!["build", config, "--slurm", "--bands", "0"], "--bands"),
    ] {
        let out = btf(&args);
        let t = text(&out);
        assert!(!out.status.success() && t.contains(flag), "{args:?}: {t}");
    }
}

/// The SLURM scripts carry any path a shell and sbatch can: a space is quoted in the
/// `#SBATCH --output` line and in the commands; a line break (which made the rest of the path
/// a line of the script), `%` (an sbatch file-name pattern) or a double quote in the output
/// folder is refused by name before anything is written; `--sbatch-args` keeps quoted
/// words together.
#[test]
fn slurm_scripts_quote_their_paths_and_refuse_what_sbatch_cannot_carry() {
    let dir = tempfile::tempdir().unwrap();
    let config = common::default_at_16(dir.path(), "velvet.toml", |t| t);
    let config = config.to_str().unwrap();
    let slurm = |out: &Path, extra: &[&str]| {
        let mut args = vec!["build", config, "--out", out.to_str().unwrap(), "--slurm"];
        args.extend(extra);
        btf(&args)
    };
    let spaced = dir.path().join("out with space");
    let o = slurm(
        &spaced,
        &["--sbatch-args", "--comment=\"a b\" --time=1:00:00"],
    );
    assert!(o.status.success(), "{}", text(&o));
    let scripts: Vec<_> = std::fs::read_dir(spaced.join("slurm"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "sbatch" || e == "sh"))
        .collect();
    assert!(scripts.len() >= 3, "{scripts:?}");
    for script in &scripts {
        let checked = Command::new("bash").arg("-n").arg(script).output().unwrap();
        assert!(
            checked.status.success(),
            "{}: {}",
            script.display(),
            text(&checked)
        );
        let body = std::fs::read_to_string(script).unwrap();
        if script.extension().is_some_and(|e| e == "sbatch") {
            let output = body
                .lines()
                .find(|l| l.starts_with("#SBATCH --output="))
                .unwrap();
            assert!(
                output.starts_with("#SBATCH --output=\"") && output.contains("out with space"),
                "{output}"
            );
            assert!(body.contains("#SBATCH --comment=\"a b\"\n"), "{body}");
            assert!(body.contains("#SBATCH --time=1:00:00\n"), "{body}");
            assert!(
                body.contains("'"),
                "the commands quote the spaced path: {body}"
            );
        }
    }
    for (bad, says) in [
        ("line\nbreak", "control character"),
        ("fifty%jpercent", "'%'"),
        ("quote\"d", "double quote"),
    ] {
        let out = dir.path().join(bad);
        let o = slurm(&out, &[]);
        let t = text(&o);
        assert!(!o.status.success() && t.contains(says), "{bad:?}: {t}");
        assert!(!out.exists(), "{bad:?}: the folder was made");
    }
    let o = slurm(
        &dir.path().join("ok"),
        &["--sbatch-args", "--comment=\"a b"],
    );
    assert!(
        !o.status.success() && text(&o).contains("unbalanced quotes"),
        "{}",
        text(&o)
    );
}

/// `btf build --stages synth` on a fresh folder synthesizes and stops there, saying how
/// to go on; it used to exit 1 with a doubled OS error, as the report wanted the material.
#[test]
fn stages_without_the_merge_write_no_report_and_succeed() {
    let dir = tempfile::tempdir().unwrap();
    let config = common::default_at_16(dir.path(), "velvet.toml", |t| {
        t.replace("turntable_steps = 4", "turntable_steps = 1")
    });
    let out = dir.path().join("out");
    let o = btf(&[
        "build",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--stages",
        "synth",
    ]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("writes the material and the report"), "{t}");
    assert!(!t.contains("os error"), "{t}");
    assert!(out.join("capture/along/manifest.toml").exists());
    assert!(!out.join("report.md").exists());
}

/// A synthetic capture's image replaced (same size, new bytes) or deleted: the synthesis
/// reruns. Its record used to hold the manifest's size only, so the build said "up to date"
/// and resampled a capture it had not made (or failed on the missing image).
#[test]
fn a_synthetic_capture_changed_by_hand_is_synthesized_again() {
    let dir = tempfile::tempdir().unwrap();
    let config = common::default_at_16(dir.path(), "velvet.toml", |t| {
        t.replace("turntable_steps = 4", "turntable_steps = 1")
    });
    let out = dir.path().join("out");
    let build = || {
        let o = btf(&[
            "build",
            config.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--state",
            "along",
            "--stages",
            "synth",
        ]);
        let t = text(&o);
        assert!(o.status.success(), "{t}");
        t
    };
    build();
    assert!(build().contains("synth.along        up to date"));
    let images: Vec<_> = std::fs::read_dir(out.join("capture/along/rot00/cam00"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "exr"))
        .collect();
    assert!(images.len() > 2, "{images:?}");
    // The same size, one byte of its last pixel changed.
    let mut bytes = std::fs::read(&images[0]).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x55;
    std::fs::write(&images[0], &bytes).unwrap();
    assert!(build().contains("synth.along        done"));
    std::fs::remove_file(&images[1]).unwrap();
    assert!(build().contains("synth.along        done"));
    assert!(images[1].exists());
    assert!(build().contains("synth.along        up to date"));
}

/// A full disk at the start of a build, at several fill levels (so it fails at different
/// writes: the scenes, a stage's input, an image, the log): every error names the file, and
/// a stage's failure names the stage. One used to say only "No space left on device". Needs
/// root to mount a small tmpfs; elsewhere it is skipped with a note.
#[test]
fn a_full_disk_names_the_file_and_the_stage() {
    let dir = tempfile::tempdir().unwrap();
    let fs = dir.path().join("fs");
    std::fs::create_dir(&fs).unwrap();
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=256k", "tmpfs"])
        .arg(&fs)
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !mounted {
        eprintln!("skipped: mounting a small tmpfs needs root");
        return;
    }
    struct Unmount<'a>(&'a Path);
    impl Drop for Unmount<'_> {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg(self.0).status();
        }
    }
    let _unmount = Unmount(&fs);
    let config = common::default_at_16(dir.path(), "velvet.toml", |t| {
        t.replace("turntable_steps = 4", "turntable_steps = 1")
    });
    let mut stages_named = 0;
    for free_kib in [0u64, 8, 56, 120] {
        for e in std::fs::read_dir(&fs).unwrap() {
            let p = e.unwrap().path();
            let _ = std::fs::remove_dir_all(&p).or_else(|_| std::fs::remove_file(&p));
        }
        // Fill all but `free_kib` (the last write stops where the disk is full).
        let fill = vec![0u8; ((256 - free_kib) << 10) as usize];
        let _ = std::fs::write(fs.join("fill"), &fill);
        let out = fs.join("out");
        let o = btf(&[
            "build",
            config.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--state",
            "along",
            "--stages",
            "synth",
        ]);
        let t = text(&o);
        assert!(!o.status.success(), "{free_kib} KiB free: {t}");
        let error = t.lines().find(|l| l.starts_with("error:")).unwrap_or("");
        assert!(error.contains("No space left"), "{free_kib} KiB free: {t}");
        assert!(
            error.contains(&format!("'{}", fs.display())),
            "{free_kib} KiB free: no file named: {t}"
        );
        assert!(!t.contains("panicked"), "{t}");
        stages_named += error.contains("stage synth.along") as usize;
    }
    assert!(stages_named > 0, "no failure named the stage");
}
