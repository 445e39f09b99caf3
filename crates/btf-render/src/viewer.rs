//! `btf view`: a window (winit) showing the renderer's frame, where the left mouse button
//! brushes on the object (a ray picked against the mesh gives the uv; a drag is one smooth
//! stroke through its samples, repainted as it grows ([`crate::brush::Drag`]), its changed
//! rectangle uploaded each frame), the right button
//! orbits, the wheel zooms and the arrow keys move the first light.
//!
//! Keys: `[` `]` brush radius, `-` `=` softness, `C` cycles the components in use (all,
//! 16/4/4, 8/2/2, 4/1/1; the pipeline is rebuilt with those constants), `Z` undoes the last
//! stroke, `S` saves the painted direction texture (`<scene>.directions.exr`), `O` loads it,
//! `Esc` quits. The title shows the frame time, the brush and the components. (No egui panel:
//! the window title and keys cover these settings without a UI stack.)

use crate::brush::{DirectionTexture, Rect};
use crate::brush::{RADIUS_RANGE, RADIUS_STEP, SOFTNESS_STEP};
use crate::cpu::View;
use crate::gpu::{GpuError, GpuRenderer};
use crate::{Prepared, RenderError};
use glam::{Vec2, Vec3};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;
use winit::application::ApplicationHandler;
use winit::event::{ElementState, MouseButton, MouseScrollDelta, WindowEvent};
use winit::event_loop::{ActiveEventLoop, EventLoop};
use winit::keyboard::{Key, NamedKey};
use winit::window::{Window, WindowId};

/// The present shader, embedded.
pub const PRESENT_SHADER: &str = include_str!("../../../shaders/present.wgsl");

/// What the viewer was asked to do.
#[derive(Clone, Debug)]
pub struct ViewerOptions {
    /// The scene.
    pub scene: PathBuf,
    /// Quit after this many frames (scripted runs, tests).
    pub frames: Option<u64>,
    /// Write the last frame here (PNG-ready linear pixels are returned to the caller).
    pub screenshot: Option<PathBuf>,
}

const COMPONENTS: [Option<[usize; 3]>; 4] =
    [None, Some([16, 4, 4]), Some([8, 2, 2]), Some([4, 1, 1])];

struct Orbit {
    target: Vec3,
    distance: f32,
    azimuth: f32,
    elevation: f32,
}

impl Orbit {
    fn eye(&self) -> Vec3 {
        self.target
            + self.distance
                * Vec3::new(
                    self.elevation.cos() * self.azimuth.cos(),
                    self.elevation.cos() * self.azimuth.sin(),
                    self.elevation.sin(),
                )
    }
}

struct Gfx {
    window: Arc<Window>,
    surface: wgpu::Surface<'static>,
    config: wgpu::SurfaceConfiguration,
    renderer: GpuRenderer,
    present: wgpu::RenderPipeline,
    present_bind: wgpu::BindGroup,
    present_uniform: wgpu::Buffer,
}

struct App {
    options: ViewerOptions,
    prepared: Prepared,
    instance: wgpu::Instance,
    gfx: Option<Gfx>,
    orbit: Orbit,
    cursor: Vec2,
    brushing: Option<crate::brush::Drag>,
    orbiting: Option<Vec2>,
    radius: f32,
    softness: f32,
    components: usize,
    /// Dye presets the P key cycles: name, factors on the dyed part, shader mode.
    presets: Vec<(String, [f32; 3], u32)>,
    preset: usize,
    drags: Vec<usize>,
    frames: u64,
    frame_ms: f64,
    error: Option<RenderError>,
    last: Option<crate::cpu::Image>,
}

/// The dye presets of the P key: the scene's own look first (its recolour, or none), then
/// navy, olive and cream, each given the material's measured dye luminance times a lightness
/// (0.6, 1, 2.5) so that it suits a dark pile and a pale one alike; presets the material
/// cannot reach are left out. Loads the dye split (and sets a neutral recolour, so that the
/// layer is uploaded) when the scene does not recolour.
fn dye_presets(prepared: &mut Prepared) -> Result<Vec<(String, [f32; 3], u32)>, RenderError> {
    use btf_merge::recolour::{DyeMap, Response, describe};
    let path = prepared.scene.material.clone();
    let dye = match prepared.material.dye.clone() {
        Some(d) => d,
        None => {
            let mut file = btf_merge::MaterialFile::open(&path)?;
            let loaded = file.load(&btf_merge::Subset {
                states: Some(Vec::new()),
                components: Some([0; 3]),
                dye: true,
            })?;
            match loaded.dye {
                Some(d) => d,
                None => match DyeMap::estimate(&prepared.material) {
                    Ok(d) => d,
                    Err(_) => return Ok(Vec::new()),
                },
            }
        }
    };
    let mut presets = Vec::new();
    match &prepared.eval.recolour {
        Some(r) => presets.push((
            "the scene's".to_string(),
            r.k,
            if r.brushed_only { 2 } else { 1 },
        )),
        None => {
            prepared.eval.set_recolour(&dye, [1.0; 3], None, false);
            presets.push(("as measured".to_string(), [1.0; 3], 0));
        }
    }
    let measured = dye.measured();
    let luminance = |c: [f64; 3]| 0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2];
    for (name, hue, lightness) in [
        ("navy", [0.04, 0.06, 0.30], 0.6),
        ("olive", [0.25, 0.25, 0.04], 1.0),
        ("cream", [0.85, 0.75, 0.55], 2.5),
    ] {
        let scale = lightness * luminance(measured) / luminance(hue);
        let target = hue.map(|h| h * scale);
        if dye.factors(target, Response::Linear, None).is_ok() {
            let k = dye.uniform_factors(target).map(|k| k as f32);
            presets.push((format!("{name} {}", describe(target)), k, 1));
        }
    }
    Ok(presets)
}

/// Runs the viewer until the window closes (or `frames` are drawn); returns the last frame
/// when a screenshot was asked for.
pub fn run(options: ViewerOptions) -> Result<Option<crate::cpu::Image>, RenderError> {
    let mut prepared = Prepared::load(&options.scene, true, true)?;
    let presets = dye_presets(&mut prepared)?;
    let event_loop =
        EventLoop::new().map_err(|e| GpuError::Device(format!("no window system: {e}")))?;
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_with_display_handle(
        Box::new(event_loop.owned_display_handle()),
    ));
    let c = &prepared.scene.scene.camera;
    let (eye, target) = (Vec3::from(c.position), Vec3::from(c.target));
    let d = eye - target;
    let orbit = Orbit {
        target,
        distance: d.length(),
        azimuth: d.y.atan2(d.x),
        elevation: (d.z / d.length()).asin(),
    };
    let radius = prepared
        .scene
        .scene
        .strokes
        .first()
        .map_or(crate::brush::DEFAULT_RADIUS, |s| s.radius);
    let mut app = App {
        options,
        prepared,
        instance,
        gfx: None,
        orbit,
        cursor: Vec2::ZERO,
        brushing: None,
        orbiting: None,
        radius,
        softness: crate::brush::DEFAULT_SOFTNESS,
        components: 0,
        presets,
        preset: 0,
        drags: Vec::new(),
        frames: 0,
        frame_ms: 0.0,
        error: None,
        last: None,
    };
    event_loop
        .run_app(&mut app)
        .map_err(|e| GpuError::Device(format!("event loop: {e}")))?;
    match app.error {
        Some(e) => Err(e),
        None => Ok(app.last),
    }
}

fn directions_path(scene: &Path) -> PathBuf {
    scene.with_extension("directions.exr")
}

impl App {
    fn view(&self) -> View {
        let [w, h] = self.prepared.scene.scene.resolution;
        View::new(
            self.orbit.eye(),
            self.orbit.target,
            Vec3::from(self.prepared.scene.scene.camera.up),
            self.prepared.scene.scene.camera.fov_deg,
            w,
            h,
        )
    }

    fn init(&mut self, event_loop: &ActiveEventLoop) -> Result<(), RenderError> {
        let [w, h] = self.prepared.scene.scene.resolution;
        let window = Arc::new(
            event_loop
                .create_window(
                    Window::default_attributes()
                        .with_title("btf view")
                        .with_inner_size(winit::dpi::PhysicalSize::new(w, h)),
                )
                .map_err(|e| GpuError::Device(format!("window: {e}")))?,
        );
        let surface = self
            .instance
            .create_surface(window.clone())
            .map_err(|e| GpuError::Device(format!("surface: {e}")))?;
        let (adapter, device, queue) = crate::gpu::open_device(&self.instance, Some(&surface))?;
        let size = window.inner_size();
        let config = surface
            .get_default_config(&adapter, size.width.max(1), size.height.max(1))
            .ok_or_else(|| GpuError::Device("the surface suits no format of the adapter".into()))?;
        surface.configure(&device, &config);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("present.wgsl"),
            source: wgpu::ShaderSource::Wgsl(PRESENT_SHADER.into()),
        });
        let present_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("present"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: false },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
            ],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("present"),
            bind_group_layouts: &[Some(&present_layout)],
            immediate_size: 0,
        });
        let present = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("present"),
            layout: Some(&layout),
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs"),
                compilation_options: Default::default(),
                buffers: &[],
            },
            primitive: Default::default(),
            depth_stencil: None,
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs"),
                compilation_options: Default::default(),
                targets: &[Some(config.format.into())],
            }),
            multiview_mask: None,
            cache: None,
        });
        let present_uniform = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("present"),
            size: 32,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut renderer = GpuRenderer::with_device(
            &adapter,
            device,
            queue,
            &self.prepared.material,
            &self.prepared.eval,
            &self.prepared.mesh,
            &self.prepared.directions,
            w,
            h,
        )?;
        renderer.set_reads_once(crate::gpu::reads_once_for(self.prepared.lights.len()));
        if let Some((_, k, mode)) = self.presets.get(self.preset) {
            renderer.set_recolour(*k, *mode);
        }
        // Made once: the frame's view never changes (the frame keeps the scene's size).
        let present_bind = renderer
            .device()
            .0
            .create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("present"),
                layout: &present_layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: present_uniform.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: wgpu::BindingResource::TextureView(renderer.target_view()),
                    },
                ],
            });
        self.gfx = Some(Gfx {
            window,
            surface,
            config,
            renderer,
            present,
            present_bind,
            present_uniform,
        });
        Ok(())
    }

    /// Reloads the material with other components and rebuilds the renderer (the component
    /// loops are pipeline constants).
    /// Cycles the components in use: only the pipeline's constants change (every layer was
    /// uploaded once), so nothing is read or uploaded again.
    fn set_components(&mut self, index: usize) {
        self.components = index % COMPONENTS.len();
        if let Some(g) = &mut self.gfx {
            let layers = match COMPONENTS[self.components] {
                Some(k) => k.map(|k| k.div_ceil(4)),
                None => [usize::MAX; 3],
            };
            g.renderer.set_layers(layers);
        }
    }

    fn upload(&self, rect: Rect) {
        if let Some(g) = &self.gfx {
            g.renderer
                .update_directions(&self.prepared.directions, rect);
        }
    }

    fn brush_to(&mut self, cursor: Vec2) {
        let (o, d) = self.view().ray(cursor.x, cursor.y);
        // Mesh uv to the direction texture's, which spans the whole mesh.
        let uv = crate::cpu::pick(&self.prepared.mesh, o, d)
            .map(|uv| uv * self.prepared.eval.direction_scale);
        let Some(drag) = self.brushing.as_mut() else {
            return;
        };
        let (rect, steps) = drag.extend(
            &mut self.prepared.directions,
            uv,
            self.radius,
            self.softness,
        );
        if let Some(n) = self.drags.last_mut() {
            *n = n.saturating_add_signed(steps as isize);
        }
        if let Some(rect) = rect {
            self.upload(rect);
        }
    }

    /// One frame: the material pass and the present pass in one encoder, one submit, no wait.
    fn redraw(&mut self) -> Result<(), RenderError> {
        let start = Instant::now();
        let view = self.view();
        let Some(g) = &self.gfx else { return Ok(()) };
        let bg = Vec3::from(self.prepared.scene.scene.background);
        let frame = match g.surface.get_current_texture() {
            wgpu::CurrentSurfaceTexture::Success(f)
            | wgpu::CurrentSurfaceTexture::Suboptimal(f) => f,
            _ => {
                g.surface.configure(g.renderer.device().0, &g.config);
                return Ok(());
            }
        };
        let (device, queue) = g.renderer.device();
        let [w, h] = self.prepared.scene.scene.resolution;
        let srgb_surface = g.config.format.is_srgb();
        let uniform = crate::gpu::present_uniform(
            [w, h],
            [g.config.width, g.config.height],
            self.prepared.scene.scene.exposure,
            srgb_surface,
        );
        queue.write_buffer(&g.present_uniform, 0, bytemuck::cast_slice(&uniform));
        let target = frame.texture.create_view(&Default::default());
        let mut enc = device.create_command_encoder(&Default::default());
        g.renderer
            .record(&mut enc, &view, &self.prepared.lights, bg);
        {
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("present"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &target,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color::BLACK),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: None,
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&g.present);
            pass.set_bind_group(0, &g.present_bind, &[]);
            pass.draw(0..3, 0..1);
        }
        queue.submit([enc.finish()]);
        queue.present(frame);
        self.frames += 1;
        let ms = start.elapsed().as_secs_f64() * 1e3;
        self.frame_ms = if self.frames == 1 {
            ms
        } else {
            0.9 * self.frame_ms + 0.1 * ms
        };
        let comps = COMPONENTS[self.components].map_or("all".to_string(), |k| format!("{k:?}"));
        let dye = self
            .presets
            .get(self.preset)
            .map_or(String::new(), |p| format!(", dye {}", p.0));
        g.window.set_title(&format!(
            "btf view: {:.1} ms/frame (CPU side), brush radius {:.3} softness {:.2}, components {comps}{dye}",
            self.frame_ms, self.radius, self.softness
        ));
        Ok(())
    }

    fn key(&mut self, key: Key, event_loop: &ActiveEventLoop) -> Result<(), RenderError> {
        let mut turn_light = |da: f32, de: f32| {
            if let Some(l) = self.prepared.lights.first_mut()
                && !l.point
            {
                let v = l.vector.normalize();
                let (mut a, mut e) = (v.y.atan2(v.x), v.z.clamp(-1.0, 1.0).asin());
                a += da;
                e = (e + de).clamp(0.02, 1.55);
                l.vector = Vec3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin());
            }
        };
        match key.as_ref() {
            Key::Named(NamedKey::Escape) => event_loop.exit(),
            Key::Named(NamedKey::ArrowLeft) => turn_light(-0.1, 0.0),
            Key::Named(NamedKey::ArrowRight) => turn_light(0.1, 0.0),
            Key::Named(NamedKey::ArrowUp) => turn_light(0.0, 0.05),
            Key::Named(NamedKey::ArrowDown) => turn_light(0.0, -0.05),
            Key::Character("[") => self.radius = (self.radius / RADIUS_STEP).max(RADIUS_RANGE[0]),
            Key::Character("]") => self.radius = (self.radius * RADIUS_STEP).min(RADIUS_RANGE[1]),
            Key::Character("-") => self.softness = (self.softness - SOFTNESS_STEP).max(0.0),
            Key::Character("=") => self.softness = (self.softness + SOFTNESS_STEP).min(1.0),
            Key::Character("c") | Key::Character("C") => self.set_components(self.components + 1),
            Key::Character("p") | Key::Character("P") if !self.presets.is_empty() => {
                self.preset = (self.preset + 1) % self.presets.len();
                let (name, k, mode) = &self.presets[self.preset];
                if let Some(g) = &mut self.gfx {
                    g.renderer.set_recolour(*k, *mode);
                }
                eprintln!("dye: {name}");
            }
            Key::Character("z") | Key::Character("Z") => {
                for _ in 0..self.drags.pop().unwrap_or(0) {
                    if let Some(rect) = self.prepared.directions.undo() {
                        self.upload(rect);
                    }
                }
            }
            Key::Character("s") | Key::Character("S") => {
                let path = directions_path(&self.options.scene);
                match self.prepared.directions.save_exr(&path) {
                    Ok(()) => eprintln!("saved the direction texture to {}", path.display()),
                    Err(e) => eprintln!("{e}"),
                }
            }
            Key::Character("o") | Key::Character("O") => {
                let path = directions_path(&self.options.scene);
                match DirectionTexture::load_exr(
                    &path,
                    self.prepared.directions.width,
                    self.prepared.directions.height,
                ) {
                    Ok(t) => {
                        self.prepared.directions = t;
                        self.drags.clear();
                        let (w, h) = (
                            self.prepared.directions.width,
                            self.prepared.directions.height,
                        );
                        self.upload(Rect {
                            x0: 0,
                            y0: 0,
                            x1: w,
                            y1: h,
                        });
                        eprintln!("loaded the direction texture from {}", path.display());
                    }
                    Err(e) => eprintln!("{e}"),
                }
            }
            _ => {}
        }
        Ok(())
    }
}

impl ApplicationHandler for App {
    fn resumed(&mut self, event_loop: &ActiveEventLoop) {
        if self.gfx.is_none() {
            if let Err(e) = self.init(event_loop) {
                self.error = Some(e);
                event_loop.exit();
                return;
            }
            if let Some(g) = &self.gfx {
                g.window.request_redraw();
            }
        }
    }

    fn window_event(&mut self, event_loop: &ActiveEventLoop, _: WindowId, event: WindowEvent) {
        // Whether the event changes what is shown (then one redraw is requested: an idle
        // window draws nothing).
        let mut changed = true;
        let result = match event {
            WindowEvent::CloseRequested => {
                event_loop.exit();
                changed = false;
                Ok(())
            }
            WindowEvent::Resized(size) => {
                if let Some(g) = &mut self.gfx {
                    g.config.width = size.width.max(1);
                    g.config.height = size.height.max(1);
                    g.surface.configure(g.renderer.device().0, &g.config);
                }
                Ok(())
            }
            WindowEvent::CursorMoved { position, .. } => {
                let (sw, sh) = self.gfx.as_ref().map_or((1.0, 1.0), |g| {
                    (g.config.width as f32, g.config.height as f32)
                });
                let [w, h] = self.prepared.scene.scene.resolution;
                // Window pixels to frame pixels (the frame is scaled to the window).
                let c = Vec2::new(
                    position.x as f32 * w as f32 / sw,
                    position.y as f32 * h as f32 / sh,
                );
                if let Some(prev) = self.orbiting {
                    let d = c - prev;
                    self.orbit.azimuth -= d.x * 0.01;
                    self.orbit.elevation = (self.orbit.elevation + d.y * 0.01).clamp(0.05, 1.55);
                    self.orbiting = Some(c);
                }
                if self.brushing.is_some() {
                    self.brush_to(c);
                }
                changed = self.orbiting.is_some() || self.brushing.is_some();
                self.cursor = c;
                Ok(())
            }
            WindowEvent::MouseInput { state, button, .. } => {
                match (button, state) {
                    (MouseButton::Left, ElementState::Pressed) => {
                        self.drags.push(0);
                        self.brushing = Some(crate::brush::Drag::default());
                        self.brush_to(self.cursor);
                    }
                    (MouseButton::Left, ElementState::Released) => self.brushing = None,
                    (MouseButton::Right, ElementState::Pressed) => {
                        self.orbiting = Some(self.cursor)
                    }
                    (MouseButton::Right, ElementState::Released) => self.orbiting = None,
                    _ => {}
                }
                Ok(())
            }
            WindowEvent::MouseWheel { delta, .. } => {
                let lines = match delta {
                    MouseScrollDelta::LineDelta(_, y) => y,
                    MouseScrollDelta::PixelDelta(p) => p.y as f32 / 40.0,
                };
                self.orbit.distance = (self.orbit.distance * 0.9f32.powf(lines)).clamp(0.05, 50.0);
                Ok(())
            }
            WindowEvent::KeyboardInput { event, .. } if event.state == ElementState::Pressed => {
                self.key(event.logical_key, event_loop)
            }
            WindowEvent::RedrawRequested => {
                changed = false;
                let r = self.redraw();
                let done = self.options.frames.is_some_and(|n| self.frames >= n);
                if done {
                    if self.options.screenshot.is_some()
                        && let Some(g) = &self.gfx
                    {
                        let bg = Vec3::from(self.prepared.scene.scene.background);
                        match g
                            .renderer
                            .frame(&self.view(), &self.prepared.lights, bg, true)
                        {
                            Ok(img) => self.last = img,
                            Err(e) => self.error = Some(e.into()),
                        }
                    }
                    event_loop.exit();
                } else if self.options.frames.is_some()
                    && let Some(g) = &self.gfx
                {
                    // Counting frames (a benchmark or a screenshot): draw continuously.
                    g.window.request_redraw();
                }
                r
            }
            _ => return,
        };
        if changed && let Some(g) = &self.gfx {
            g.window.request_redraw();
        }
        if let Err(e) = result {
            self.error = Some(e);
            event_loop.exit();
        }
    }
}
