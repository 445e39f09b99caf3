//! `btf web`: the browser viewer (`web/`, plain JavaScript on WebGPU, drawing with
//! `shaders/render.wgsl` itself) served with a material and a scene on 127.0.0.1, or written
//! out as a static site.
//!
//! The page's files and both shaders are embedded in the binary, so `btf web` needs nothing
//! beside it. The scene is turned into what the page cannot compute without porting Rust:
//! `scene.json` (camera, lights with environment maps already cut into directional lights,
//! strokes, sampling, exposure) and `mesh.bin` (the mesh's vertices as `btf render` uploads
//! them, then its indices). The material is served as it is, with HTTP range requests
//! (`Range: bytes=A-B` answered `206 Partial Content`), which the page uses to fetch its
//! components progressively. The server is a small one on std's `TcpListener` (one thread
//! per connection, `Connection: close`): it serves a handful of files to one browser, and
//! no HTTP crate is needed for that.

use anyhow::{Context, Result, bail};
use btf_render::scene::{LoadedScene, Scene};
use std::io::{BufRead, BufReader, Read, Seek, SeekFrom, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

/// The page's files, embedded: (URL path, content type, text).
const PAGE: [(&str, &str, &str); 7] = [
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
        "brush.js",
        "text/javascript",
        include_str!("../../../web/brush.js"),
    ),
    (
        "camera.js",
        "text/javascript",
        include_str!("../../../web/camera.js"),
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

/// `btf web`.
pub fn web(a: &WebArgs) -> Result<()> {
    let site = build_site(a.material, a.scene)?;
    if let Some(dir) = a.out {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create '{}'", dir.display()))?;
        for (name, _, bytes) in &site.files {
            let path = dir.join(name);
            btf_core::io::write_atomically(&path, |f| f.write_all(bytes))
                .with_context(|| format!("cannot write '{}'", path.display()))?;
        }
        let to = dir.join(&site.material.0);
        std::fs::copy(&site.material.1, &to)
            .with_context(|| format!("cannot copy the material to '{}'", to.display()))?;
        println!(
            "wrote the viewer, the scene and the material to '{}': serve that folder with any \
             static server that answers HTTP range requests (206 Partial Content)",
            dir.display()
        );
        return Ok(());
    }
    let listener = TcpListener::bind((a.bind, a.port))
        .with_context(|| format!("cannot listen on {}:{}", a.bind, a.port))?;
    let addr = listener.local_addr()?;
    println!(
        "serving '{}' at http://{addr}/ (Ctrl-C stops)",
        site.material.1.display()
    );
    std::io::stdout().flush()?;
    let site = Arc::new(site);
    for stream in listener.incoming() {
        let Ok(stream) = stream else { continue };
        let site = site.clone();
        std::thread::spawn(move || {
            // A broken connection is the browser's business, not the server's.
            let _ = serve(stream, &site);
        });
    }
    Ok(())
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
        })
        .map_or_else(|| "material.material".to_string(), str::to_string);
    let sampling = |filter| match filter {
        btf_render::shade::Filter::Nearest => 0,
        btf_render::shade::Filter::Linear => 1,
        btf_render::shade::Filter::Mipmap => 2,
        btf_render::shade::Filter::Anisotropic => 3,
    };
    let scale = glam::Vec2::ONE / s.mesh.uv_extent();
    let json = serde_json::json!({
        "material": name,
        "scene": loaded.path.display().to_string(),
        "resolution": s.resolution,
        "exposure": s.exposure,
        "background": s.background,
        "direction_resolution": s.direction_resolution,
        "filter": sampling(s.filter),
        "tiling": match s.tiling {
            btf_render::shade::Tiling::Plain => 0,
            btf_render::shade::Tiling::Seamless => 1,
        },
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
        "mesh": {
            "vertices": mesh.positions.len(),
            "indices": mesh.indices.len(),
        },
    });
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

/// A byte range of a resource of `len` bytes asked for by a `Range` header.
#[derive(Debug, PartialEq, Eq)]
enum Range {
    /// The whole resource (no header, or one this server does not split, such as several
    /// ranges: RFC 9110 lets a server answer those with the whole resource).
    Whole,
    /// Bytes `start..end` (end exclusive).
    Part(u64, u64),
    /// Nothing of it can be served (416).
    Unsatisfiable,
}

/// Parses `bytes=A-B`, `bytes=A-` and `bytes=-N` against a resource of `len` bytes.
fn parse_range(header: Option<&str>, len: u64) -> Range {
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

/// Answers one request on `stream`.
fn serve(stream: TcpStream, site: &Site) -> std::io::Result<()> {
    stream.set_read_timeout(Some(Duration::from_secs(10)))?;
    stream.set_write_timeout(Some(Duration::from_secs(60)))?;
    let mut reader = BufReader::new(stream.try_clone()?).take(16 * 1024);
    let mut request = String::new();
    reader.read_line(&mut request)?;
    let mut range = None;
    loop {
        let mut line = String::new();
        if reader.read_line(&mut line)? == 0 || line.trim().is_empty() {
            break;
        }
        if let Some((k, v)) = line.split_once(':')
            && k.trim().eq_ignore_ascii_case("range")
        {
            range = Some(v.trim().to_string());
        }
    }
    let mut out = std::io::BufWriter::new(stream);
    let mut parts = request.split_whitespace();
    let (method, target) = (parts.next().unwrap_or(""), parts.next().unwrap_or("/"));
    let head = method == "HEAD";
    if method != "GET" && !head {
        return status(&mut out, "405 Method Not Allowed", "GET and HEAD only\n");
    }
    let path = target.split(['?', '#']).next().unwrap_or("/");
    let path = path.trim_start_matches('/');
    let path = if path.is_empty() { "index.html" } else { path };
    if path == site.material.0 {
        return serve_file(&mut out, &site.material.1, range.as_deref(), head);
    }
    let Some((_, kind, bytes)) = site.files.iter().find(|(n, _, _)| n == path) else {
        return status(&mut out, "404 Not Found", "no such file\n");
    };
    write!(
        out,
        "HTTP/1.1 200 OK\r\nContent-Type: {kind}\r\nContent-Length: {}\r\n\
         Cache-Control: no-cache\r\nConnection: close\r\n\r\n",
        bytes.len()
    )?;
    if !head {
        out.write_all(bytes)?;
    }
    out.flush()
}

fn status(out: &mut impl Write, code: &str, body: &str) -> std::io::Result<()> {
    write!(
        out,
        "HTTP/1.1 {code}\r\nContent-Type: text/plain\r\nContent-Length: {}\r\n\
         Connection: close\r\n\r\n{body}",
        body.len()
    )?;
    out.flush()
}

/// The material, whole or one range of it, read from disk per request (a rebuilt material
/// is served as it is now).
fn serve_file(
    out: &mut impl Write,
    path: &Path,
    range: Option<&str>,
    head: bool,
) -> std::io::Result<()> {
    let Ok(mut file) = std::fs::File::open(path) else {
        return status(out, "404 Not Found", "the material cannot be read\n");
    };
    let len = file.metadata()?.len();
    let (code, start, end) = match parse_range(range, len) {
        Range::Whole => ("200 OK", 0, len),
        Range::Part(a, b) => ("206 Partial Content", a, b),
        Range::Unsatisfiable => {
            write!(
                out,
                "HTTP/1.1 416 Range Not Satisfiable\r\nContent-Range: bytes */{len}\r\n\
                 Content-Length: 0\r\nConnection: close\r\n\r\n"
            )?;
            return out.flush();
        }
    };
    write!(
        out,
        "HTTP/1.1 {code}\r\nContent-Type: application/octet-stream\r\nAccept-Ranges: bytes\r\n\
         Content-Length: {}\r\nCache-Control: no-cache\r\nConnection: close\r\n",
        end - start
    )?;
    if code.starts_with("206") {
        write!(out, "Content-Range: bytes {start}-{}/{len}\r\n", end - 1)?;
    }
    write!(out, "\r\n")?;
    if !head {
        file.seek(SeekFrom::Start(start))?;
        std::io::copy(&mut (&mut file).take(end - start), out)?;
    }
    out.flush()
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
    }
}
