//! Live tracking: every frame is extracted (DISK, ALIKED or SuperPoint) and matched to the
//! previous one (and to a keyframe) on the GPU, and its tracks are drawn by a render pipeline
//! that reads the matcher's buffers directly: no match is read back. The window's surface is on the
//! matcher's device.
//!
//! ```sh
//! cargo run --release --example track                       # a camera gliding over a bundled photo
//! cargo run --release --example track -- --frames DIR      # a folder of images, in name order
//! cargo run --release --example track -- --extractor aliked-n16 --keyframe 30
//! cargo run --release --example track -- --headless 10 --out target/track   # PNGs, no window
//! ```
//!
//! The title shows each frame's extract, match and draw times, keypoints and stop layer. The
//! loop never waits for the GPU: frame t + 1's work is a task polled once per redraw while
//! frame t is drawn and presented.

mod draw;
mod frames;
mod tracker;

use std::path::PathBuf;
use std::sync::Arc;

use clap::Parser;
use lightglue_wgpu::{
    extract, ExtractOptions, ExtractorKind, GpuContext, Matcher, MatcherConfig, Weights,
};

use draw::Renderer;
use frames::Source;
use tracker::{describe, Settings, Tracker};

#[derive(Parser)]
#[command(about = "LightGlue tracking in a window, drawn from the GPU's matches")]
struct Args {
    /// A folder of frames (jpg or png, in name order); default: a camera path over
    /// assets/DSC_0410.JPG.
    #[arg(long)]
    frames: Option<PathBuf>,
    /// Frame size, WxH (a folder's frames are resized to it).
    #[arg(long, default_value = "640x480", value_parser = parse_size)]
    size: (u32, u32),
    /// disk, aliked-n16, aliked-n16rot, aliked-n32, aliked-t16 or superpoint.
    #[arg(long, default_value = "disk")]
    extractor: ExtractorKind,
    /// Keypoints per frame.
    #[arg(long, default_value_t = 512)]
    max_keypoints: usize,
    /// Frames of tracks drawn.
    #[arg(long, default_value_t = 8)]
    trail: usize,
    /// Also match each frame to a keyframe, renewed every this many frames.
    #[arg(long)]
    keyframe: Option<usize>,
    /// Renders this many frames to PNG files in --out, without a window.
    #[arg(long)]
    headless: Option<usize>,
    /// Folder of the headless PNGs.
    #[arg(long, default_value = "target/track")]
    out: PathBuf,
    /// Headless: also writes each frame's matches from the read-back API
    /// (`matches_NNNN.json`: [x0, y0, x1, y1] per match), to check the drawing against.
    #[arg(long)]
    dump_matches: bool,
    /// With a window: exits after presenting this many frames.
    #[arg(long)]
    exit_after: Option<usize>,
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s.split_once('x').ok_or("expected WxH, e.g. 640x480")?;
    let p = |v: &str| v.parse::<u32>().map_err(|e| format!("{v}: {e}"));
    let size = (p(w)?, p(h)?);
    if size.0 < 32 || size.1 < 32 {
        return Err("frames must be at least 32x32".into());
    }
    Ok(size)
}

fn main() {
    let args = Args::parse();
    let run = match args.headless {
        Some(n) => headless::run(&args, n),
        None => window::run(&args),
    };
    if let Err(e) = run {
        eprintln!("track: {e}");
        std::process::exit(1);
    }
}

/// The source, extractor, matcher and renderer on `gpu`, drawing into `format`.
fn tracker(args: &Args, gpu: &GpuContext, format: wgpu::TextureFormat) -> Result<Tracker, String> {
    let source = match &args.frames {
        Some(dir) => Source::folder(dir, Some(args.size))?,
        None => {
            let photo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/DSC_0410.JPG");
            Source::synth(&photo, args.size)?
        }
    };
    let e = |e: lightglue_wgpu::Error| e.to_string();
    let extractor: Arc<dyn extract::Extractor> =
        Arc::from(extract::pretrained(gpu, args.extractor).map_err(e)?);
    let weights =
        Weights::from_file(args.extractor.matcher_weights().path().map_err(e)?).map_err(e)?;
    let matcher = Arc::new(Matcher::new(gpu, &weights, MatcherConfig::default()).map_err(e)?);
    let settings = Settings {
        options: ExtractOptions {
            max_keypoints: Some(args.max_keypoints),
            resize: None,
            detection_threshold: None,
        },
        trail: args.trail.max(1),
        keyframe: args.keyframe.filter(|&k| k > 0),
    };
    let renderer = Renderer::new(gpu.device(), format);
    Ok(Tracker::new(
        gpu.clone(),
        (extractor, matcher),
        renderer,
        source,
        settings,
    ))
}

mod headless {
    //! N frames rendered into a texture and written as PNG files.

    use super::*;

    const FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;

    pub fn run(args: &Args, n: usize) -> Result<(), String> {
        let gpu = GpuContext::new().map_err(|e| e.to_string())?;
        let mut tracker = tracker(args, &gpu, FORMAT)?;
        std::fs::create_dir_all(&args.out).map_err(|e| format!("{}: {e}", args.out.display()))?;
        let (w, h) = tracker.source.size();
        let target = draw::target(gpu.device(), (w, h), FORMAT);
        let view = target.create_view(&Default::default());
        let n = tracker.source.len().map_or(n, |len| len.min(n));
        let mut done = 0;
        while done < n {
            let Some(f) = tracker.step()? else {
                // The frame loop's one poll per frame; nothing to draw yet.
                std::thread::sleep(std::time::Duration::from_micros(200));
                continue;
            };
            let t = f.t;
            tracker.draw(&view);
            let png = args.out.join(format!("frame_{t:04}.png"));
            save(&gpu, &target, (w, h), &png)?;
            if args.dump_matches {
                dump(&tracker, &args.out.join(format!("matches_{t:04}.json")))?;
            }
            println!("{}", describe(tracker.history.back().expect("frame")));
            done += 1;
        }
        println!("wrote {done} frames to {}", args.out.display());
        Ok(())
    }

    /// The target as a PNG (the readback of a picture, not of matches).
    fn save(
        gpu: &GpuContext,
        target: &wgpu::Texture,
        (w, h): (u32, u32),
        path: &std::path::Path,
    ) -> Result<(), String> {
        let row = (4 * w).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
        let buffer = gpu.device().create_buffer(&wgpu::BufferDescriptor {
            label: Some("png"),
            size: (row * h) as u64,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc = gpu.device().create_command_encoder(&Default::default());
        enc.copy_texture_to_buffer(
            target.as_image_copy(),
            wgpu::TexelCopyBufferInfo {
                buffer: &buffer,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(row),
                    rows_per_image: None,
                },
            },
            target.size(),
        );
        gpu.queue().submit([enc.finish()]);
        let slice = buffer.slice(..);
        slice.map_async(wgpu::MapMode::Read, |_| {});
        gpu.device()
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| e.to_string())?;
        let data = slice.get_mapped_range().map_err(|e| e.to_string())?;
        let mut rgba = Vec::with_capacity((4 * w * h) as usize);
        for y in 0..h as usize {
            rgba.extend_from_slice(&data[y * row as usize..][..4 * w as usize]);
        }
        image::RgbaImage::from_raw(w, h, rgba)
            .expect("size")
            .save(path)
            .map_err(|e| format!("{}: {e}", path.display()))
    }

    /// The newest frame's matches to the previous one through the read-back API.
    fn dump(tracker: &Tracker, path: &std::path::Path) -> Result<(), String> {
        let h = &tracker.history;
        let mut rows = Vec::new();
        if h.len() >= 2 {
            let (a, b) = (&h[h.len() - 2].features, &h[h.len() - 1].features);
            let m = tracker
                .matcher
                .match_gpu_features(a, b)
                .map_err(|e| e.to_string())?;
            let g = &tracker.gpu;
            let ka = a.download(g).map_err(|e| e.to_string())?.keypoints;
            let kb = b.download(g).map_err(|e| e.to_string())?.keypoints;
            for [i, j] in m.matches {
                let (p, q) = (ka[i as usize], kb[j as usize]);
                rows.push(format!("[{},{},{},{}]", p[0], p[1], q[0], q[1]));
            }
        }
        std::fs::write(path, format!("[{}]\n", rows.join(",")))
            .map_err(|e| format!("{}: {e}", path.display()))
    }
}

mod window {
    //! A winit window whose surface is on the matcher's device.

    use super::*;
    use winit::application::ApplicationHandler;
    use winit::event::WindowEvent;
    use winit::event_loop::{ActiveEventLoop, EventLoop};
    use winit::window::{Window, WindowId};

    struct Shown {
        window: Arc<Window>,
        surface: wgpu::Surface<'static>,
        config: wgpu::SurfaceConfiguration,
        tracker: Tracker,
        /// Frames of the sequence presented.
        presented: usize,
        last_shown: Option<usize>,
    }

    struct App<'a> {
        args: &'a Args,
        shown: Option<Shown>,
        error: Option<String>,
    }

    pub fn run(args: &Args) -> Result<(), String> {
        let event_loop = EventLoop::new()
            .map_err(|e| format!("{e} (no display? run with --headless N, or under xvfb-run)"))?;
        let mut app = App {
            args,
            shown: None,
            error: None,
        };
        event_loop.run_app(&mut app).map_err(|e| e.to_string())?;
        if let Some(e) = app.error {
            return Err(e);
        }
        let presented = app.shown.map_or(0, |s| s.presented);
        println!("presented {presented} frames");
        Ok(())
    }

    impl App<'_> {
        fn open(&mut self, el: &ActiveEventLoop) -> Result<Shown, String> {
            let (w, h) = self.args.size;
            let attrs = Window::default_attributes()
                .with_title("lightglue-wgpu track")
                .with_inner_size(winit::dpi::PhysicalSize::new(w, h));
            let window = Arc::new(el.create_window(attrs).map_err(|e| e.to_string())?);
            let instance = wgpu::Instance::new(
                wgpu::InstanceDescriptor::new_without_display_handle_from_env(),
            );
            let surface = instance
                .create_surface(window.clone())
                .map_err(|e| e.to_string())?;
            let adapter =
                pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
                    compatible_surface: Some(&surface),
                    ..Default::default()
                }))
                .map_err(|e| format!("no adapter for the window: {e}"))?;
            let (device, queue) =
                pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
                    label: Some("track"),
                    required_features: adapter.features() & GpuContext::optional_features(),
                    required_limits: adapter.limits(),
                    ..Default::default()
                }))
                .map_err(|e| e.to_string())?;
            let gpu = GpuContext::from_device(device, queue, Some(&adapter.get_info()));
            let size = window.inner_size();
            let mut config = surface
                .get_default_config(&adapter, size.width.max(1), size.height.max(1))
                .ok_or("the surface does not suit this adapter")?;
            let caps = surface.get_capabilities(&adapter);
            if let Some(f) = caps.formats.iter().find(|f| !f.is_srgb()) {
                config.format = *f;
            }
            surface.configure(gpu.device(), &config);
            let tracker = tracker(self.args, &gpu, config.format)?;
            Ok(Shown {
                window,
                surface,
                config,
                tracker,
                presented: 0,
                last_shown: None,
            })
        }

        /// One redraw: poll the frame in flight, draw the newest finished one, present.
        fn redraw(&mut self, el: &ActiveEventLoop) -> Result<(), String> {
            let Some(s) = self.shown.as_mut() else {
                return Ok(());
            };
            s.tracker.step()?;
            let texture = match s.surface.get_current_texture() {
                wgpu::CurrentSurfaceTexture::Success(t)
                | wgpu::CurrentSurfaceTexture::Suboptimal(t) => t,
                wgpu::CurrentSurfaceTexture::Outdated | wgpu::CurrentSurfaceTexture::Lost => {
                    s.surface.configure(s.tracker.gpu.device(), &s.config);
                    return Ok(());
                }
                _ => return Ok(()),
            };
            let view = texture.texture.create_view(&Default::default());
            if s.tracker.draw(&view).is_none() {
                // Nothing finished yet: clear.
                let mut enc = s
                    .tracker
                    .gpu
                    .device()
                    .create_command_encoder(&Default::default());
                drop(enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                    label: Some("clear"),
                    color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                        view: &view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(wgpu::Color::BLACK),
                            store: wgpu::StoreOp::Store,
                        },
                    })],
                    ..Default::default()
                }));
                s.tracker.gpu.queue().submit([enc.finish()]);
            }
            s.window.pre_present_notify();
            s.tracker.gpu.queue().present(texture);
            if let Some(f) = s.tracker.history.back() {
                if s.last_shown != Some(f.t) {
                    s.last_shown = Some(f.t);
                    s.presented += 1;
                    let line = describe(f);
                    println!("{line}");
                    s.window.set_title(&format!("track — {line}"));
                }
            }
            let done = self.args.exit_after.is_some_and(|n| s.presented >= n)
                || s.tracker.finished() && self.args.exit_after.is_some();
            if done {
                el.exit();
            }
            Ok(())
        }
    }

    impl ApplicationHandler for App<'_> {
        fn resumed(&mut self, el: &ActiveEventLoop) {
            if self.shown.is_some() {
                return;
            }
            match self.open(el) {
                Ok(s) => self.shown = Some(s),
                Err(e) => {
                    self.error = Some(e);
                    el.exit();
                }
            }
        }

        fn window_event(&mut self, el: &ActiveEventLoop, _: WindowId, event: WindowEvent) {
            match event {
                WindowEvent::CloseRequested => el.exit(),
                WindowEvent::Resized(size) => {
                    if let Some(s) = self.shown.as_mut() {
                        s.config.width = size.width.max(1);
                        s.config.height = size.height.max(1);
                        s.surface.configure(s.tracker.gpu.device(), &s.config);
                    }
                }
                WindowEvent::RedrawRequested => {
                    if let Err(e) = self.redraw(el) {
                        self.error = Some(e);
                        el.exit();
                    }
                }
                _ => {}
            }
        }

        fn about_to_wait(&mut self, _: &ActiveEventLoop) {
            if let Some(s) = &self.shown {
                s.window.request_redraw();
            }
        }
    }
}
