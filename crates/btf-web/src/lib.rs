//! The browser viewer behind `btf web`: the viewer (`web/`, plain JavaScript on WebGPU, drawing with
//! `shaders/render.wgsl` itself) served with a material and a scene on 127.0.0.1, or written
//! out as a static site.
//!
//! The page's files and both shaders are embedded in the binary, so `btf web` needs nothing
//! beside it. The scene is turned into what the page cannot compute without porting Rust:
//! `scene.json` (camera, lights with environment maps already cut into directional lights,
//! strokes, sampling, exposure) and `mesh.bin` (the mesh's vertices as `btf render` uploads
//! them, then its indices). The material is served as it is, with HTTP range requests
//! (`Range: bytes=A-B` answered `206 Partial Content`), which the page uses to fetch its
//! components progressively.
//!
//! The server is a small one on std's `TcpListener`, hardened for one browser on the same
//! machine rather than for the open internet (see "What `btf web` is safe for" in the
//! README): it serves a fixed list of files, so an HTTP crate would bring more surface than
//! it takes away. Its limits: at most [`MAX_CONNECTIONS`] connections, each on a thread with
//! a small stack, and when all are taken the one that has waited longest for its request
//! head is closed for the newcomer, or else the slowest reader of an answer (one whose
//! write has waited over [`SLOW_READER_WAIT`] for it), so neither idle clients nor slow
//! readers can lock a browser out;
//! one deadline for the whole request head; heads over 16 KiB answered 431, non-UTF-8 or
//! malformed ones 400; on a loopback address only loopback `Host`s (DNS rebinding); the
//! material opened once at start and served from that handle with an `ETag`, so a file
//! rebuilt mid-session never mixes two versions in one page.

pub mod generated;
pub mod http_head;

use crate::http_head::{HEAD_LIMIT, Head, HeadError, Range, head_end, parse_head, parse_range};
use anyhow::{Context, Result, bail};
use btf_render::scene::{LoadedScene, Scene};
use std::collections::VecDeque;
use std::fs::File;
use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::os::unix::fs::{FileExt, MetadataExt};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The most connections served at once (each a thread with a [`STACK_BYTES`] stack).
pub const MAX_CONNECTIONS: usize = 64;

/// Each connection thread's stack: it reads a head of at most 16 KiB and copies the material
/// through a 64 KiB buffer on the heap.
const STACK_BYTES: usize = 256 << 10;

/// The time a client has to send its whole request head.
const HEAD_DEADLINE: Duration = Duration::from_secs(10);

/// [`HEAD_DEADLINE`], or `BTF_WEB_HEAD_DEADLINE_MS` where set (the tests' slow senders).
fn head_deadline() -> Duration {
    std::env::var("BTF_WEB_HEAD_DEADLINE_MS")
        .ok()
        .and_then(|v| v.parse().ok())
        .map_or(HEAD_DEADLINE, Duration::from_millis)
}

/// The time one write of the answer may block (a client that stops reading is dropped).
const WRITE_TIMEOUT: Duration = Duration::from_secs(30);

/// A reader whose answer's current write has waited this long for it to read is closed for
/// a newcomer when every connection is taken (the one that has kept its write waiting
/// longest). A browser on the same machine keeps up with every write; a reader that takes
/// 2 KB every 8 s keeps a write of 64 KiB waiting for minutes, and its slot for nothing. A
/// slow reader is never closed while slots are free.
pub const SLOW_READER_WAIT: Duration = Duration::from_secs(1);

/// The page's files, embedded: (URL path, content type, text).
const PAGE: [(&str, &str, &str); 12] = [
    (
        "generated.js",
        "text/javascript",
        include_str!("../../../web/generated.js"),
    ),
    (
        "index.html",
        "text/html; charset=utf-8",
        include_str!("../../../web/index.html"),
    ),
    (
        "viewer.js",
        "text/javascript",
        include_str!("../../../web/viewer.js"),
    ),
    (
        "material.js",
        "text/javascript",
        include_str!("../../../web/material.js"),
    ),
    (
        "fetch.js",
        "text/javascript",
        include_str!("../../../web/fetch.js"),
    ),
    (
        "brush.js",
        "text/javascript",
        include_str!("../../../web/brush.js"),
    ),
    (
        "camera.js",
        "text/javascript",
        include_str!("../../../web/camera.js"),
    ),
    (
        "gpu.js",
        "text/javascript",
        include_str!("../../../web/gpu.js"),
    ),
    (
        "loading.js",
        "text/javascript",
        include_str!("../../../web/loading.js"),
    ),
    (
        "controls.js",
        "text/javascript",
        include_str!("../../../web/controls.js"),
    ),
    ("render.wgsl", "text/wgsl", btf_render::gpu::SHADER),
    (
        "present.wgsl",
        "text/wgsl",
        btf_render::viewer::PRESENT_SHADER,
    ),
];

/// The scene `btf web` shows when none is given: configs/scenes/velvet-plane.toml.
const DEFAULT_SCENE: &str = include_str!("../../../configs/scenes/velvet-plane.toml");

/// What `btf web` was asked to do.
pub struct WebArgs<'a> {
    /// The material to show.
    pub material: &'a Path,
    /// The scene (camera, lights, mesh); the embedded plane scene by default.
    pub scene: Option<&'a Path>,
    /// Address to listen on.
    pub bind: &'a str,
    /// Port (0: any free one).
    pub port: u16,
    /// Write the static site into this folder instead of serving.
    pub out: Option<&'a Path>,
}

/// Everything the server hands out.
struct Site {
    /// (URL path, content type, bytes) of the generated and embedded files.
    files: Vec<(String, &'static str, Vec<u8>)>,
    /// URL path of the material and its file.
    material: (String, PathBuf),
}

/// The material as served: opened once, so every answer comes from the same version of it.
struct Served {
    file: File,
    len: u64,
    /// A strong validator of this version: device, inode, length and modification time.
    etag: String,
}

impl Served {
    fn open(path: &Path) -> Result<Self> {
        let file = File::open(path)
            .with_context(|| format!("cannot read the material '{}'", path.display()))?;
        let m = file.metadata()?;
        Ok(Self {
            len: m.len(),
            etag: format!(
                "\"{:x}-{:x}-{:x}-{:x}.{:x}\"",
                m.dev(),
                m.ino(),
                m.len(),
                m.mtime(),
                m.mtime_nsec()
            ),
            file,
        })
    }
}

/// What the connection threads share.
struct Shared {
    site: Site,
    material: Served,
    /// Refuse `Host`s other than loopback ones (the server listens on loopback).
    loopback_only: bool,
    /// The time a client has to send its request head.
    head_deadline: Duration,
    /// Connections being served now.
    active: AtomicUsize,
    /// The connections served now, oldest first: the ones to close when every slot is
    /// taken ([`Shared::evict`]).
    conns: Mutex<VecDeque<Conn>>,
    next_id: AtomicU64,
}

/// A connection being served: its id, a handle to close it by, and once its head is read,
/// what its answer's writes wait for ([`Waits`]).
struct Conn {
    id: u64,
    stream: TcpStream,
    answer: Option<Arc<Waits>>,
}

/// When the write an answer is in began (ms after `since`, plus one), 0 between writes.
struct Waits {
    since: Instant,
    writing: AtomicU64,
}

impl Waits {
    /// How long the write now under way has waited, if one is.
    fn waited(&self) -> Option<Duration> {
        let began = self.writing.load(Ordering::Relaxed).checked_sub(1)?;
        Some(
            self.since
                .elapsed()
                .saturating_sub(Duration::from_millis(began)),
        )
    }
}

impl Shared {
    fn conns(&self) -> std::sync::MutexGuard<'_, VecDeque<Conn>> {
        self.conns.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Closes one connection for a newcomer, when every slot is taken: the one that has
    /// waited longest for its request head, or else the reader whose answer's write has
    /// waited longest for it, past [`SLOW_READER_WAIT`]. Its thread ends at once (its read
    /// or write fails) and gives the slot back.
    fn evict(&self) {
        let mut conns = self.conns();
        let waiting = conns.iter().position(|c| c.answer.is_none());
        let slowest = || {
            conns
                .iter()
                .enumerate()
                .filter_map(|(i, c)| Some((i, c.answer.as_ref()?.waited()?)))
                .filter(|(_, w)| *w >= SLOW_READER_WAIT)
                .max_by_key(|(_, w)| *w)
                .map(|(i, _)| i)
        };
        if let Some(i) = waiting.or_else(slowest)
            && let Some(c) = conns.remove(i)
        {
            let _ = c.stream.shutdown(Shutdown::Both);
        }
    }

    /// Notes that connection `id` has read its head and writes its answer, timed by `waits`:
    /// from now on it is closed for a newcomer only as a slow reader.
    fn answering(&self, id: u64, waits: Arc<Waits>) {
        if let Some(c) = self.conns().iter_mut().find(|c| c.id == id) {
            c.answer = Some(waits);
        }
    }
}

/// The answer's stream, timing each write (what [`Shared::evict`] judges a reader by).
struct Timed<'a> {
    stream: &'a TcpStream,
    waits: &'a Waits,
}

impl Write for Timed<'_> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let w = self.waits;
        w.writing
            .store(w.since.elapsed().as_millis() as u64 + 1, Ordering::Relaxed);
        let n = (&mut &*self.stream).write(buf);
        w.writing.store(0, Ordering::Relaxed);
        n
    }

    fn flush(&mut self) -> std::io::Result<()> {
        (&mut &*self.stream).flush()
    }
}

/// A taken connection slot, given back when the connection ends.
struct Slot<'a> {
    shared: &'a Shared,
    id: u64,
}

impl Drop for Slot<'_> {
    fn drop(&mut self) {
        self.shared.conns().retain(|c| c.id != self.id);
        self.shared.active.fetch_sub(1, Ordering::SeqCst);
    }
}

/// `btf web`.
pub fn web(a: &WebArgs) -> Result<()> {
    let site = build_site(a.material, a.scene)?;
    if let Some(dir) = a.out {
        return write_site(&site, dir);
    }
    let listener = TcpListener::bind((a.bind, a.port))
        .with_context(|| format!("cannot listen on {}:{}", a.bind, a.port))?;
    let addr = listener.local_addr()?;
    let loopback_only = addr.ip().is_loopback();
    let shared = Arc::new(Shared {
        material: Served::open(&site.material.1)?,
        site,
        loopback_only,
        head_deadline: head_deadline(),
        active: AtomicUsize::new(0),
        conns: Mutex::new(VecDeque::new()),
        next_id: AtomicU64::new(0),
    });
    println!(
        "serving '{}' at http://{addr}/ (Ctrl-C stops)",
        shared.site.material.1.display()
    );
    if !loopback_only {
        eprintln!(
            "warning: listening on {addr}, not on loopback: anyone who can reach this machine \
             on port {} can read the material and the scene; there is no authentication and \
             no encryption",
            addr.port()
        );
    }
    std::io::stdout().flush()?;
    for stream in listener.incoming() {
        let Ok(stream) = stream else {
            // Out of file descriptors, or a connection reset before it was accepted: let
            // others end, then go on.
            std::thread::sleep(Duration::from_millis(10));
            continue;
        };
        accept(&shared, stream);
    }
    Ok(())
}

/// Writes the static site into `dir`: every file through the crash-safe writer, the material
/// copied unless `dir` already holds it (copying a file onto itself would empty it).
fn write_site(site: &Site, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create '{}'", dir.display()))?;
    for (name, _, bytes) in &site.files {
        let path = dir.join(name);
        btf_core::io::write_atomically(&path, |f| f.write_all(bytes))
            .with_context(|| format!("cannot write '{}'", path.display()))?;
    }
    let to = dir.join(&site.material.0);
    let copied = btf_core::io::copy_atomically(&site.material.1, &to)
        .with_context(|| format!("cannot copy the material to '{}'", to.display()))?;
    if !copied {
        println!("'{}' is the material itself: left as it is", to.display());
    }
    println!(
        "wrote the viewer, the scene and the material to '{}': serve that folder with any \
         static server that answers HTTP range requests (206 Partial Content)",
        dir.display()
    );
    Ok(())
}

/// Takes a connection slot for `stream` (closing one for it when all are taken:
/// [`Shared::evict`]) and serves it on a thread of its own; answers 503 when no slot can be
/// had or no thread started.
fn accept(shared: &Arc<Shared>, stream: TcpStream) {
    if shared.active.load(Ordering::SeqCst) >= MAX_CONNECTIONS {
        shared.evict();
        let waited = Instant::now();
        while shared.active.load(Ordering::SeqCst) >= MAX_CONNECTIONS
            && waited.elapsed() < Duration::from_millis(100)
        {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    if shared.active.fetch_add(1, Ordering::SeqCst) >= MAX_CONNECTIONS {
        shared.active.fetch_sub(1, Ordering::SeqCst);
        return busy(stream);
    }
    let id = shared.next_id.fetch_add(1, Ordering::SeqCst);
    match stream.try_clone() {
        Ok(clone) => shared.conns().push_back(Conn {
            id,
            stream: clone,
            answer: None,
        }),
        Err(_) => {
            shared.active.fetch_sub(1, Ordering::SeqCst);
            return busy(stream);
        }
    }
    let for_thread = shared.clone();
    // If the thread cannot start (out of memory or threads), the closure and the stream
    // in it are dropped: give the slot back and tell the client.
    let spare = stream.try_clone();
    let started = std::thread::Builder::new()
        .name("btf-web".into())
        .stack_size(STACK_BYTES)
        .spawn(move || {
            let slot = Slot {
                shared: &for_thread,
                id,
            };
            // A broken connection is the browser's business, not the server's.
            let _ = serve(stream, &slot);
        });
    if started.is_err() {
        shared.conns().retain(|c| c.id != id);
        shared.active.fetch_sub(1, Ordering::SeqCst);
        if let Ok(s) = spare {
            busy(s);
        }
    }
}

/// 503 with a hint to retry, written without blocking the accepting thread for long.
fn busy(stream: TcpStream) {
    let _ = stream.set_write_timeout(Some(Duration::from_millis(200)));
    let mut s = &stream;
    let _ = s.write_all(
        b"HTTP/1.1 503 Service Unavailable\r\nRetry-After: 1\r\nContent-Type: text/plain\r\n\
          Content-Length: 20\r\nConnection: close\r\n\r\ntoo many connections",
    );
    let _ = stream.shutdown(Shutdown::Write);
}

/// Loads the scene (its `material` replaced by `material`) and makes the site's files.
fn build_site(material: &Path, scene: Option<&Path>) -> Result<Site> {
    let meta = std::fs::metadata(material)
        .with_context(|| format!("cannot read the material '{}'", material.display()))?;
    if !meta.is_file() {
        bail!("'{}' is not a material file", material.display());
    }
    let mut loaded: LoadedScene = match scene {
        Some(path) => Scene::load(path)?,
        None => Scene::parse(DEFAULT_SCENE, Path::new("configs/scenes/velvet-plane.toml"))?,
    };
    loaded.material = material.to_owned();
    let mesh = loaded.mesh()?;
    let lights = loaded.lights()?;
    let s = &loaded.scene;
    let name = material
        .file_name()
        .and_then(|n| n.to_str())
        .filter(|n| {
            n.bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b))
                && !PAGE.iter().any(|(page, _, _)| page == n)
                && !["scene.json", "mesh.bin"].contains(n)
        })
        .map_or_else(|| "material.material".to_string(), str::to_string);
    let scale = glam::Vec2::ONE / s.mesh.uv_extent();
    let g = btf_render::gpu::globals_layout();
    let globals = serde_json::json!({
        "bytes": g.bytes,
        "light_bytes": g.light_bytes,
        "max_lights": g.max_lights,
        "offsets": g
            .offsets
            .iter()
            .map(|(k, v)| (k.to_string(), serde_json::json!(v)))
            .collect::<serde_json::Map<_, _>>(),
    });
    let json = serde_json::json!({
        "material": name,
        "scene": loaded.path.display().to_string(),
        "resolution": s.resolution,
        "exposure": s.exposure,
        "background": s.background,
        "direction_resolution": s.direction_resolution,
        "filter": s.filter.code(),
        "tiling": s.tiling.code(),
        // The uniform block's layout, from gpu.rs's struct: the page writes it with these.
        "globals": globals,
        "components": s.components,
        "direction_scale": [scale.x, scale.y],
        "camera": {
            "position": s.camera.position,
            "target": s.camera.target,
            "up": s.camera.up,
            "fov_deg": s.camera.fov_deg,
        },
        "lights": lights.iter().map(|l| serde_json::json!({
            "vector": l.vector.to_array(),
            "point": l.point,
            "rgb": l.rgb.to_array(),
        })).collect::<Vec<_>>(),
        "strokes": s.strokes,
        // The scene's recolour (linear RGB target, region); the page's colour input sets
        // its own.
        "recolour": s.recolour.as_ref().map(|r| serde_json::json!({
            "to": btf_merge::recolour::parse_colour(&r.to).unwrap_or([1.0; 3]),
            "region": match r.region {
                btf_render::scene::RecolourRegion::All => "all",
                btf_render::scene::RecolourRegion::Brushed => "brushed",
            },
        })),
        "mesh": {
            "vertices": mesh.positions.len(),
            "indices": mesh.indices.len(),
        },
    });
    // As the renderer uploads them (btf_render::gpu::VERTEX_ATTRIBUTES).
    let mut mesh_bin = Vec::new();
    for v in mesh.vertices() {
        for x in v {
            mesh_bin.extend_from_slice(&x.to_le_bytes());
        }
    }
    for i in &mesh.indices {
        mesh_bin.extend_from_slice(&i.to_le_bytes());
    }
    let mut files: Vec<(String, &'static str, Vec<u8>)> = PAGE
        .iter()
        .map(|(n, t, text)| (n.to_string(), *t, text.as_bytes().to_vec()))
        .collect();
    files.push((
        "scene.json".into(),
        "application/json",
        serde_json::to_vec_pretty(&json)?,
    ));
    files.push(("mesh.bin".into(), "application/octet-stream", mesh_bin));
    Ok(Site {
        files,
        material: (name, material.to_owned()),
    })
}

/// How reading a request head ended, other than with a head.
enum NoHead {
    /// The client closed, or was closed for a newcomer: nothing to answer.
    Gone,
    /// The deadline passed (408).
    Late,
    /// Too long (431).
    TooLarge,
}

/// Reads a request head from `stream` within `deadline` in all (however slowly the bytes
/// come), at most [`HEAD_LIMIT`] bytes of it.
fn read_head(stream: &TcpStream, deadline: Duration) -> Result<Vec<u8>, NoHead> {
    let deadline = Instant::now() + deadline;
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 2048];
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(NoHead::Late);
        }
        stream
            .set_read_timeout(Some(left))
            .map_err(|_| NoHead::Gone)?;
        let n = match (&mut &*stream).read(&mut chunk) {
            Ok(0) => return Err(NoHead::Gone),
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return Err(NoHead::Late);
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(_) => return Err(NoHead::Gone),
        };
        // Look for the end only where it can have arrived (3 bytes back for a split CRLFCRLF).
        let from = buf.len().saturating_sub(3);
        buf.extend_from_slice(&chunk[..n]);
        if let Some(end) = head_end(&buf[from..]) {
            buf.truncate(from + end);
            return if buf.len() > HEAD_LIMIT {
                Err(NoHead::TooLarge)
            } else {
                Ok(buf)
            };
        }
        if buf.len() > HEAD_LIMIT {
            return Err(NoHead::TooLarge);
        }
    }
}

/// Answers one request on `stream`.
fn serve(stream: TcpStream, slot: &Slot) -> std::io::Result<()> {
    let shared = slot.shared;
    stream.set_write_timeout(Some(WRITE_TIMEOUT))?;
    let head = read_head(&stream, shared.head_deadline);
    // Past its head a connection is no longer the first to go for a newcomer: only as a
    // slow reader of its answer.
    let waits = Arc::new(Waits {
        since: Instant::now(),
        writing: AtomicU64::new(0),
    });
    shared.answering(slot.id, waits.clone());
    let mut out = std::io::BufWriter::new(Timed {
        stream: &stream,
        waits: &waits,
    });
    let head = match head {
        Ok(bytes) => parse_head(&bytes),
        Err(NoHead::Gone) => return Ok(()),
        Err(NoHead::Late) => {
            return status(
                &mut out,
                "408 Request Timeout",
                "the request head came too slowly\n",
                false,
            );
        }
        Err(NoHead::TooLarge) => Err(HeadError::TooLarge),
    };
    let head = match head {
        Ok(head) => head,
        Err(e) => return status(&mut out, e.status(), &e.message(), false),
    };
    let is_head = head.method == "HEAD";
    match answer(&head, shared, &mut out, is_head) {
        Ok(result) => result,
        Err(e) => status(&mut out, e.status(), &e.message(), is_head),
    }?;
    drop(out);
    let _ = stream.shutdown(Shutdown::Write);
    Ok(())
}

/// Answers a parsed request; `Err` is a bad request, answered by the caller.
fn answer(
    head: &Head,
    shared: &Shared,
    out: &mut impl Write,
    is_head: bool,
) -> Result<std::io::Result<()>, HeadError> {
    let host = head.field("host")?;
    let range = head.field("range")?;
    let if_range = head.field("if-range")?;
    if head.method != "GET" && !is_head {
        return Ok(status(
            out,
            "405 Method Not Allowed",
            "GET and HEAD only\n",
            false,
        ));
    }
    if shared.loopback_only && !host.is_some_and(crate::http_head::is_loopback_host) {
        return Ok(status(
            out,
            "403 Forbidden",
            "this server answers only requests for localhost or a loopback address\n",
            is_head,
        ));
    }
    let path = head.path();
    let path = if path.is_empty() { "index.html" } else { path };
    let site = &shared.site;
    if path == site.material.0 {
        // A Range is honoured only for the version it was asked against.
        let range = match if_range {
            Some(tag) if tag != shared.material.etag => None,
            _ => range,
        };
        return Ok(serve_material(out, &shared.material, range, is_head));
    }
    let Some((_, kind, bytes)) = site.files.iter().find(|(n, _, _)| n == path) else {
        return Ok(status(out, "404 Not Found", "no such file\n", is_head));
    };
    Ok((|| {
        write!(
            out,
            "HTTP/1.1 200 OK\r\nContent-Type: {kind}\r\nContent-Length: {}\r\n\
             Cache-Control: no-cache\r\nConnection: close\r\n\r\n",
            bytes.len()
        )?;
        if !is_head {
            out.write_all(bytes)?;
        }
        out.flush()
    })())
}

/// A short plain-text answer; for HEAD, the same head with no body.
fn status(out: &mut impl Write, code: &str, body: &str, is_head: bool) -> std::io::Result<()> {
    write!(
        out,
        "HTTP/1.1 {code}\r\nContent-Type: text/plain\r\nContent-Length: {}\r\n{}\
         Connection: close\r\n\r\n",
        body.len(),
        if code.starts_with("405") {
            "Allow: GET, HEAD\r\n"
        } else {
            ""
        }
    )?;
    if !is_head {
        out.write_all(body.as_bytes())?;
    }
    out.flush()
}

/// The material, whole or one range of it, from the handle opened at start.
fn serve_material(
    out: &mut impl Write,
    m: &Served,
    range: Option<&str>,
    is_head: bool,
) -> std::io::Result<()> {
    let len = m.len;
    let (code, start, end) = match parse_range(range, len) {
        Range::Whole => ("200 OK", 0, len),
        Range::Part(a, b) => ("206 Partial Content", a, b),
        Range::Unsatisfiable => {
            write!(
                out,
                "HTTP/1.1 416 Range Not Satisfiable\r\nContent-Range: bytes */{len}\r\n\
                 ETag: {}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n",
                m.etag
            )?;
            return out.flush();
        }
    };
    write!(
        out,
        "HTTP/1.1 {code}\r\nContent-Type: application/octet-stream\r\nAccept-Ranges: bytes\r\n\
         ETag: {}\r\nContent-Length: {}\r\nCache-Control: no-cache\r\nConnection: close\r\n",
        m.etag,
        end - start
    )?;
    if code.starts_with("206") {
        write!(out, "Content-Range: bytes {start}-{}/{len}\r\n", end - 1)?;
    }
    write!(out, "\r\n")?;
    if !is_head {
        let mut buf = vec![0u8; 64 << 10];
        let mut at = start;
        while at < end {
            let n = ((end - at) as usize).min(buf.len());
            m.file.read_exact_at(&mut buf[..n], at)?;
            out.write_all(&buf[..n])?;
            at += n as u64;
        }
    }
    out.flush()
}
