//! Matches two images with DISK + LightGlue on the GPU and writes the matches as JSON and as a
//! picture.
//!
//! ```sh
//! cargo run --release --example match_pair -- assets/DSC_0410.JPG assets/DSC_0411.JPG
//! ```
//!
//! DISK's keypoints and descriptors stay on the GPU and go straight into the matcher; only
//! the keypoints, the matches and the per-layer counts come back.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use clap::Parser;
use lightglue_wgpu::disk::{Disk, DiskConfig, GpuKeypoints};
use lightglue_wgpu::pretrained::Pretrained;
use lightglue_wgpu::{GpuContext, Matcher, MatcherConfig, Matches, Weights};
use serde_json::json;

/// Match two images with DISK + LightGlue (WGSL on wgpu).
///
/// Reads JPEG and PNG. EXIF orientation is not honoured: images are used as stored, as
/// OpenCV's imread with IMREAD_IGNORE_ORIENTATION would read them (the official pipeline's
/// cv2.imread rotates by EXIF; this does not).
#[derive(Parser, Debug)]
#[command(name = "match_pair", version)]
struct Args {
    /// First image (JPEG or PNG).
    image0: PathBuf,
    /// Second image (JPEG or PNG).
    image1: PathBuf,
    /// DISK keypoints per image at most.
    #[arg(long, default_value_t = 2048)]
    max_keypoints: usize,
    /// Long side of the images as DISK sees them (kornia's antialiased resize); 0 keeps
    /// the images' size.
    #[arg(long, default_value_t = 1024)]
    resize: u32,
    /// Early exit when this fraction of points is confident (the paper's α); negative
    /// disables early exit.
    #[arg(long, default_value_t = 0.95, allow_negative_numbers = true)]
    depth_confidence: f32,
    /// Point pruning confidence; negative disables pruning.
    #[arg(long, default_value_t = 0.99, allow_negative_numbers = true)]
    width_confidence: f32,
    /// Matches need a score above this.
    #[arg(long, default_value_t = 0.1)]
    filter_threshold: f32,
    /// Where the JSON goes.
    #[arg(long, default_value = "matches.json")]
    output: PathBuf,
    /// Where the picture goes (PNG: both images side by side, matches coloured by score).
    #[arg(long, default_value = "matches.png")]
    viz: PathBuf,
    /// Write no picture.
    #[arg(long)]
    no_viz: bool,
    /// Folder with disk_depth.safetensors and disk_lightglue.safetensors (default: the
    /// weights cache, filled by tools/fetch_weights.sh or downloaded on first use).
    #[arg(long)]
    weights_dir: Option<PathBuf>,
}

type Res<T> = Result<T, String>;

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("match_pair: {}", e.replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}

/// A file written under a temporary name beside its destination and renamed into place, so
/// a failed run leaves nothing half-written. Created up front: an unwritable path fails
/// before the work.
struct Pending {
    tmp: PathBuf,
    dst: PathBuf,
    file: Option<File>,
}

impl Pending {
    fn create(dst: &Path) -> Res<Self> {
        let name = dst
            .file_name()
            .ok_or_else(|| format!("{}: not a file path", dst.display()))?;
        let tmp = dst.with_file_name(format!(
            ".{}.{}.tmp",
            name.to_string_lossy(),
            std::process::id()
        ));
        let file =
            File::create(&tmp).map_err(|e| format!("cannot write {}: {e}", dst.display()))?;
        Ok(Self {
            tmp,
            dst: dst.to_path_buf(),
            file: Some(file),
        })
    }

    fn finish(mut self, bytes: &[u8]) -> Res<()> {
        let mut f = self.file.take().expect("open");
        f.write_all(bytes)
            .and_then(|_| f.sync_all())
            .map_err(|e| format!("cannot write {}: {e}", self.dst.display()))?;
        drop(f);
        std::fs::rename(&self.tmp, &self.dst)
            .map_err(|e| format!("cannot write {}: {e}", self.dst.display()))
    }
}

impl Drop for Pending {
    fn drop(&mut self) {
        // Still here: not renamed (an error, or a rename that failed).
        let _ = std::fs::remove_file(&self.tmp);
    }
}

fn load_image(path: &Path) -> Res<image::RgbImage> {
    let shown = path.display();
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read {shown}: {e}"))?;
    let format =
        image::guess_format(&bytes).map_err(|_| format!("{shown}: not a JPEG or PNG image"))?;
    if !matches!(format, image::ImageFormat::Jpeg | image::ImageFormat::Png) {
        return Err(format!(
            "{shown}: {format:?} images are not supported (JPEG or PNG)"
        ));
    }
    // The JPEG decoder conceals damage (a truncated scan becomes grey, garbage decodes as
    // noise); the file's structure is checked first so that such files are refused.
    if format == image::ImageFormat::Jpeg {
        check_jpeg(&bytes).map_err(|e| format!("{shown}: {e}"))?;
    }
    let img =
        image::load_from_memory_with_format(&bytes, format).map_err(|e| format!("{shown}: {e}"))?;
    let (w, h) = (img.width(), img.height());
    if w < 16 || h < 16 {
        return Err(format!(
            "{shown}: {w}×{h} pixels; DISK needs at least 16×16"
        ));
    }
    Ok(img.to_rgb8())
}

/// Walks a JPEG's markers: segments must fit the file, the entropy-coded data between them
/// may only hold stuffed bytes (FF 00) and restart markers, every marker must be one JPEG
/// defines, and the end-of-image marker must be reached.
fn check_jpeg(b: &[u8]) -> Res<()> {
    let truncated = || "truncated JPEG (no end-of-image marker)".to_string();
    let mut i = 2;
    loop {
        // A marker, after optional fill bytes.
        if i >= b.len() {
            return Err(truncated());
        }
        if b[i] != 0xff {
            return Err(format!("corrupt JPEG (no marker at byte {i})"));
        }
        while i < b.len() && b[i] == 0xff {
            i += 1;
        }
        let Some(&m) = b.get(i) else {
            return Err(truncated());
        };
        i += 1;
        match m {
            0xd9 => return Ok(()),
            0x01 | 0xd0..=0xd7 => continue,
            0xc0..=0xcf | 0xda..=0xfe => {}
            _ => return Err(format!("corrupt JPEG (marker FF{m:02X} at byte {})", i - 2)),
        }
        let Some(len) = b
            .get(i..i + 2)
            .map(|l| u16::from_be_bytes([l[0], l[1]]) as usize)
        else {
            return Err(truncated());
        };
        if len < 2 {
            return Err(format!("corrupt JPEG (segment length {len} at byte {i})"));
        }
        i += len;
        if m == 0xda {
            // Entropy-coded data up to the next marker that is not a restart.
            loop {
                let Some(&v) = b.get(i) else {
                    return Err(truncated());
                };
                if v == 0xff {
                    match b.get(i + 1) {
                        None => return Err(truncated()),
                        Some(0x00) | Some(0xd0..=0xd7) => i += 2,
                        Some(_) => break,
                    }
                } else {
                    i += 1;
                }
            }
        }
    }
}

/// The released file `p`: in `--weights-dir` when given, else from the weights cache.
fn weights_file(dir: &Option<PathBuf>, p: Pretrained) -> Res<PathBuf> {
    match dir {
        Some(d) => Ok(d.join(p.cache_name())),
        None => p.path().map_err(|e| e.to_string()),
    }
}

fn ms(t: Instant) -> f64 {
    (t.elapsed().as_secs_f64() * 1e4).round() / 10.0
}

fn run(args: &Args) -> Res<()> {
    let t_total = Instant::now();
    let json_out = Pending::create(&args.output)?;
    let png_out = if args.no_viz {
        None
    } else {
        Some(Pending::create(&args.viz)?)
    };

    let t = Instant::now();
    let images = [load_image(&args.image0)?, load_image(&args.image1)?];
    let t_load = ms(t);

    let t = Instant::now();
    let disk_file = weights_file(&args.weights_dir, Pretrained::DiskDepth)?;
    let matcher_file = weights_file(&args.weights_dir, Pretrained::DiskLightGlue)?;
    let gpu = GpuContext::new().map_err(|e| e.to_string())?;
    let disk = Disk::from_file(&gpu, disk_file).map_err(|e| e.to_string())?;
    let weights = Weights::from_file(matcher_file).map_err(|e| e.to_string())?;
    let config = MatcherConfig::default()
        .with_depth_confidence(args.depth_confidence)
        .with_width_confidence(args.width_confidence)
        .with_filter_threshold(args.filter_threshold);
    let matcher = Matcher::new(&gpu, &weights, config.clone()).map_err(|e| e.to_string())?;
    let t_setup = ms(t);

    let disk_config = DiskConfig {
        max_keypoints: Some(args.max_keypoints),
        resize: (args.resize > 0).then_some(args.resize),
        ..DiskConfig::default()
    };
    let mut t_extract = [0.0; 2];
    let mut feats: Vec<GpuKeypoints> = Vec::new();
    for (i, img) in images.iter().enumerate() {
        let t = Instant::now();
        let k = disk
            .extract_gpu_rgb8(img.as_raw(), img.width(), img.height(), &disk_config)
            .map_err(|e| format!("{}: {e}", [&args.image0, &args.image1][i].display()))?;
        t_extract[i] = ms(t);
        feats.push(k);
    }

    let t = Instant::now();
    let m = matcher
        .match_gpu_features(&feats[0].features(), &feats[1].features())
        .map_err(|e| e.to_string())?;
    let t_match = ms(t);

    let kpts: Vec<Vec<[f32; 2]>> = feats
        .iter()
        .map(|f| -> Res<Vec<[f32; 2]>> {
            let v: Vec<f32> = if f.count == 0 {
                Vec::new()
            } else {
                gpu.read(&f.keypoints, 0, 2 * f.count)
                    .map_err(|e| e.to_string())?
            };
            Ok(v.chunks_exact(2).map(|c| [c[0], c[1]]).collect())
        })
        .collect::<Res<_>>()?;
    let stop = m.stop_layer;
    let pruned = |p: &[u32]| p.iter().filter(|&&l| (l as usize) < stop).count();
    let adapter = gpu.adapter();

    let viz_note = png_out.as_ref().map(|p| p.dst.display().to_string());
    let t_viz = Instant::now();
    if let Some(png) = png_out {
        let picture = viz::render(
            &images,
            &kpts,
            &m,
            &viz::Caption {
                names: [file_name(&args.image0), file_name(&args.image1)],
                stop_layer: stop,
                n_layers: config.n_layers,
                keypoints: [kpts[0].len(), kpts[1].len()],
            },
        );
        let mut bytes = Vec::new();
        picture
            .write_to(
                &mut std::io::Cursor::new(&mut bytes),
                image::ImageFormat::Png,
            )
            .map_err(|e| format!("encoding the picture: {e}"))?;
        png.finish(&bytes)?;
    }
    let t_viz = ms(t_viz);

    let round = |v: f32| (v as f64 * 1000.0).round() / 1000.0;
    // The shortest decimal that reads back as the f32 given.
    let exact = |v: f32| v.to_string().parse::<f64>().unwrap_or(v as f64);
    let points = |k: &[[f32; 2]]| {
        k.iter()
            .map(|p| [round(p[0]), round(p[1])])
            .collect::<Vec<_>>()
    };
    let doc = json!({
        "image0": {"path": args.image0.display().to_string(), "width": images[0].width(), "height": images[0].height(), "keypoints": kpts[0].len()},
        "image1": {"path": args.image1.display().to_string(), "width": images[1].width(), "height": images[1].height(), "keypoints": kpts[1].len()},
        "num_matches": m.matches.len(),
        "stop_layer": stop,
        "n_layers": config.n_layers,
        "pruning": {
            "pruned0": pruned(&m.prune0),
            "pruned1": pruned(&m.prune1),
            "prune0": m.prune0,
            "prune1": m.prune1,
        },
        "matches": m.matches,
        "scores": m.scores.iter().map(|&s| exact(s)).collect::<Vec<_>>(),
        "keypoints0": points(&kpts[0]),
        "keypoints1": points(&kpts[1]),
        "config": {
            "max_keypoints": args.max_keypoints,
            "resize": disk_config.resize,
            "depth_confidence": exact(args.depth_confidence),
            "width_confidence": exact(args.width_confidence),
            "filter_threshold": exact(args.filter_threshold),
        },
        "timings_ms": {
            "load": t_load,
            "setup": t_setup,
            "extract": t_extract[0] + t_extract[1],
            "extract0": t_extract[0],
            "extract1": t_extract[1],
            "match": t_match,
            "viz": t_viz,
            "total": ms(t_total),
        },
        "device": {
            "adapter": adapter.name,
            "backend": format!("{:?}", adapter.backend),
            "device_type": format!("{:?}", adapter.device_type),
        },
        "viz": viz_note,
    });
    let text = serde_json::to_string_pretty(&doc).map_err(|e| e.to_string())?;
    json_out.finish(text.as_bytes())?;
    println!(
        "{} matches ({} / {} keypoints, stop layer {stop}/{}); extract {:.0} ms, match {:.0} ms on {} ({:?})",
        m.matches.len(),
        kpts[0].len(),
        kpts[1].len(),
        config.n_layers,
        t_extract[0] + t_extract[1],
        t_match,
        adapter.name,
        adapter.backend
    );
    println!("wrote {}", args.output.display());
    if let Some(p) = viz_note {
        println!("wrote {p}");
    }
    Ok(())
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// The picture: both images side by side at a common height under a caption bar, keypoints
/// as dots, matches as anti-aliased lines coloured by score (red → yellow → green), the
/// strongest drawn last.
mod viz {
    use super::Matches;
    use image::{Rgb, RgbImage};

    /// What the caption says.
    pub struct Caption {
        pub names: [String; 2],
        pub stop_layer: usize,
        pub n_layers: usize,
        pub keypoints: [usize; 2],
    }

    const GAP: u32 = 12;
    const BAR: u32 = 60;
    const MAX_HEIGHT: u32 = 800;
    const BACKGROUND: [f32; 3] = [24.0, 24.0, 28.0];

    /// Red (0) → yellow (0.5) → green (1).
    pub fn ramp(s: f32) -> [f32; 3] {
        let s = s.clamp(0.0, 1.0);
        if s < 0.5 {
            [230.0, 40.0 + 400.0 * s, 40.0]
        } else {
            [230.0 - 400.0 * (s - 0.5), 240.0, 40.0 + 40.0 * (s - 0.5)]
        }
    }

    struct Canvas {
        w: u32,
        h: u32,
        px: Vec<[f32; 3]>,
    }

    impl Canvas {
        fn blend(&mut self, x: i64, y: i64, c: [f32; 3], a: f32) {
            if x < 0 || y < 0 || x >= self.w as i64 || y >= self.h as i64 || a <= 0.0 {
                return;
            }
            let p = &mut self.px[(y as u32 * self.w + x as u32) as usize];
            let a = a.min(1.0);
            for k in 0..3 {
                p[k] += (c[k] - p[k]) * a;
            }
        }

        /// An anti-aliased line `width` pixels wide: each pixel near it (visited once, column
        /// by column along the major axis) is covered by its distance to the segment.
        fn line(&mut self, a: [f32; 2], b: [f32; 2], width: f32, c: [f32; 3], alpha: f32) {
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let len = (dx * dx + dy * dy).sqrt().max(1e-6);
            let (ux, uy) = (dx / len, dy / len);
            let r = width / 2.0;
            let steep = dy.abs() > dx.abs();
            // Major axis m, minor axis n.
            let (am, an, bm, bn) = if steep {
                (a[1], a[0], b[1], b[0])
            } else {
                (a[0], a[1], b[0], b[1])
            };
            let slope = if (bm - am).abs() > 1e-6 {
                (bn - an) / (bm - am)
            } else {
                0.0
            };
            let reach = (r + 1.0) * (1.0 + slope * slope).sqrt();
            let (m0, m1) = (am.min(bm).floor() as i64 - 1, am.max(bm).ceil() as i64 + 1);
            for m in m0..=m1 {
                let centre = an + slope * (m as f32 - am).clamp(am.min(bm) - am, am.max(bm) - am);
                for n in (centre - reach).floor() as i64..=(centre + reach).ceil() as i64 {
                    let (px, py) = if steep { (n, m) } else { (m, n) };
                    let (qx, qy) = (px as f32 - a[0], py as f32 - a[1]);
                    let along = (qx * ux + qy * uy).clamp(0.0, len);
                    let (ex, ey) = (qx - along * ux, qy - along * uy);
                    let cover = (r + 0.5 - (ex * ex + ey * ey).sqrt()).clamp(0.0, 1.0);
                    self.blend(px, py, c, alpha * cover);
                }
            }
        }

        fn disc(&mut self, p: [f32; 2], r: f32, c: [f32; 3], alpha: f32) {
            let reach = (r + 1.0).ceil() as i64;
            let (cx, cy) = (p[0].round() as i64, p[1].round() as i64);
            for y in cy - reach..=cy + reach {
                for x in cx - reach..=cx + reach {
                    let d = ((x as f32 - p[0]).powi(2) + (y as f32 - p[1]).powi(2)).sqrt();
                    self.blend(x, y, c, alpha * (r + 0.5 - d).clamp(0.0, 1.0));
                }
            }
        }

        fn rect(&mut self, x0: u32, y0: u32, w: u32, h: u32, c: [f32; 3]) {
            for y in y0..(y0 + h).min(self.h) {
                for x in x0..(x0 + w).min(self.w) {
                    self.px[(y * self.w + x) as usize] = c;
                }
            }
        }

        /// Text in the built-in 5×7 font, `scale` pixels per dot; returns the width drawn.
        fn text(&mut self, x: u32, y: u32, s: &str, scale: u32, c: [f32; 3]) -> u32 {
            let mut cx = x;
            for ch in s.chars() {
                let g = super::font::glyph(ch);
                for (row, bits) in g.iter().enumerate() {
                    for col in 0..5 {
                        if bits & (0x10 >> col) != 0 {
                            self.rect(cx + col * scale, y + row as u32 * scale, scale, scale, c);
                        }
                    }
                }
                cx += 6 * scale;
            }
            cx - x
        }
    }

    fn resized(img: &RgbImage, h: u32) -> RgbImage {
        if img.height() == h {
            return img.clone();
        }
        let w = ((img.width() as f64 * h as f64 / img.height() as f64).round() as u32).max(1);
        image::imageops::resize(img, w, h, image::imageops::FilterType::Triangle)
    }

    pub fn render(
        images: &[RgbImage; 2],
        kpts: &[Vec<[f32; 2]>],
        m: &Matches,
        cap: &Caption,
    ) -> RgbImage {
        let h = images[0].height().min(images[1].height()).min(MAX_HEIGHT);
        let shown = [resized(&images[0], h), resized(&images[1], h)];
        let scale = [
            h as f32 / images[0].height() as f32,
            h as f32 / images[1].height() as f32,
        ];
        let x1 = shown[0].width() + GAP;
        let (w, total_h) = (x1 + shown[1].width(), h + BAR);
        let mut cv = Canvas {
            w,
            h: total_h,
            px: vec![BACKGROUND; (w * total_h) as usize],
        };
        for (i, img) in shown.iter().enumerate() {
            let ox = if i == 0 { 0 } else { x1 };
            for (x, y, p) in img.enumerate_pixels() {
                // Slightly dimmed so the overlay stands out.
                cv.px[((y + BAR) * w + ox + x) as usize] =
                    [p[0] as f32 * 0.8, p[1] as f32 * 0.8, p[2] as f32 * 0.8];
            }
        }
        // Keypoint (x, y) of image i in canvas coordinates (pixel centres).
        let at = |i: usize, k: [f32; 2]| {
            let ox = if i == 0 { 0.0 } else { x1 as f32 };
            [
                (k[0] + 0.5) * scale[i] - 0.5 + ox,
                (k[1] + 0.5) * scale[i] - 0.5 + BAR as f32,
            ]
        };
        for (i, k) in kpts.iter().enumerate() {
            for &p in k {
                cv.disc(at(i, p), 1.2, [120.0, 190.0, 255.0], 0.55);
            }
        }
        let mut order: Vec<usize> = (0..m.matches.len()).collect();
        order.sort_by(|&a, &b| m.scores[a].total_cmp(&m.scores[b]));
        for &n in &order {
            let [i, j] = m.matches[n];
            let (a, b) = (at(0, kpts[0][i as usize]), at(1, kpts[1][j as usize]));
            let c = ramp(m.scores[n]);
            cv.line(a, b, 1.0, c, 0.45);
            cv.disc(a, 2.0, c, 1.0);
            cv.disc(b, 2.0, c, 1.0);
        }
        // Caption: names, counts, and the colour ramp.
        let white = [235.0, 235.0, 235.0];
        let grey = [160.0, 160.0, 170.0];
        let mut x = 10;
        x += cv.text(x, 8, &format!("{} MATCHES", m.matches.len()), 3, white);
        x += 24;
        cv.text(
            x,
            14,
            &format!("STOP LAYER {}/{}", cap.stop_layer, cap.n_layers),
            2,
            white,
        );
        let line2 = format!(
            "{} ({} KPTS)  -  {} ({} KPTS)",
            cap.names[0].to_uppercase(),
            cap.keypoints[0],
            cap.names[1].to_uppercase(),
            cap.keypoints[1]
        );
        cv.text(10, 38, &line2, 2, grey);
        // Ramp legend at the right.
        let (lw, lx) = (200u32, w.saturating_sub(200 + 30));
        if lx > x + 300 {
            cv.text(lx - 70, 14, "SCORE", 2, grey);
            for k in 0..lw {
                let c = ramp(k as f32 / (lw - 1) as f32);
                cv.rect(lx + k, 12, 1, 16, c);
            }
            cv.text(lx - 5, 34, "0", 2, grey);
            cv.text(lx + lw - 5, 34, "1", 2, grey);
        }
        let mut out = RgbImage::new(w, total_h);
        for (i, p) in cv.px.iter().enumerate() {
            out.put_pixel(
                i as u32 % w,
                i as u32 / w,
                Rgb([p[0] as u8, p[1] as u8, p[2] as u8]),
            );
        }
        out
    }
}

/// A 5×7 bitmap font (uppercase, digits and some punctuation), one byte per row, bit 4 =
/// leftmost column; drawn for this tool.
mod font {
    const GLYPHS: &[(char, [&str; 7])] = &[
        (
            'A',
            [
                ".###.", "#...#", "#...#", "#####", "#...#", "#...#", "#...#",
            ],
        ),
        (
            'B',
            [
                "####.", "#...#", "#...#", "####.", "#...#", "#...#", "####.",
            ],
        ),
        (
            'C',
            [
                ".###.", "#...#", "#....", "#....", "#....", "#...#", ".###.",
            ],
        ),
        (
            'D',
            [
                "####.", "#...#", "#...#", "#...#", "#...#", "#...#", "####.",
            ],
        ),
        (
            'E',
            [
                "#####", "#....", "#....", "####.", "#....", "#....", "#####",
            ],
        ),
        (
            'F',
            [
                "#####", "#....", "#....", "####.", "#....", "#....", "#....",
            ],
        ),
        (
            'G',
            [
                ".###.", "#...#", "#....", "#.###", "#...#", "#...#", ".####",
            ],
        ),
        (
            'H',
            [
                "#...#", "#...#", "#...#", "#####", "#...#", "#...#", "#...#",
            ],
        ),
        (
            'I',
            [
                ".###.", "..#..", "..#..", "..#..", "..#..", "..#..", ".###.",
            ],
        ),
        (
            'J',
            [
                "..###", "...#.", "...#.", "...#.", "...#.", "#..#.", ".##..",
            ],
        ),
        (
            'K',
            [
                "#...#", "#..#.", "#.#..", "##...", "#.#..", "#..#.", "#...#",
            ],
        ),
        (
            'L',
            [
                "#....", "#....", "#....", "#....", "#....", "#....", "#####",
            ],
        ),
        (
            'M',
            [
                "#...#", "##.##", "#.#.#", "#.#.#", "#...#", "#...#", "#...#",
            ],
        ),
        (
            'N',
            [
                "#...#", "#...#", "##..#", "#.#.#", "#..##", "#...#", "#...#",
            ],
        ),
        (
            'O',
            [
                ".###.", "#...#", "#...#", "#...#", "#...#", "#...#", ".###.",
            ],
        ),
        (
            'P',
            [
                "####.", "#...#", "#...#", "####.", "#....", "#....", "#....",
            ],
        ),
        (
            'Q',
            [
                ".###.", "#...#", "#...#", "#...#", "#.#.#", "#..#.", ".##.#",
            ],
        ),
        (
            'R',
            [
                "####.", "#...#", "#...#", "####.", "#.#..", "#..#.", "#...#",
            ],
        ),
        (
            'S',
            [
                ".####", "#....", "#....", ".###.", "....#", "....#", "####.",
            ],
        ),
        (
            'T',
            [
                "#####", "..#..", "..#..", "..#..", "..#..", "..#..", "..#..",
            ],
        ),
        (
            'U',
            [
                "#...#", "#...#", "#...#", "#...#", "#...#", "#...#", ".###.",
            ],
        ),
        (
            'V',
            [
                "#...#", "#...#", "#...#", "#...#", "#...#", ".#.#.", "..#..",
            ],
        ),
        (
            'W',
            [
                "#...#", "#...#", "#...#", "#.#.#", "#.#.#", "#.#.#", ".#.#.",
            ],
        ),
        (
            'X',
            [
                "#...#", "#...#", ".#.#.", "..#..", ".#.#.", "#...#", "#...#",
            ],
        ),
        (
            'Y',
            [
                "#...#", "#...#", ".#.#.", "..#..", "..#..", "..#..", "..#..",
            ],
        ),
        (
            'Z',
            [
                "#####", "....#", "...#.", "..#..", ".#...", "#....", "#####",
            ],
        ),
        (
            '0',
            [
                ".###.", "#...#", "#..##", "#.#.#", "##..#", "#...#", ".###.",
            ],
        ),
        (
            '1',
            [
                "..#..", ".##..", "..#..", "..#..", "..#..", "..#..", ".###.",
            ],
        ),
        (
            '2',
            [
                ".###.", "#...#", "....#", "...#.", "..#..", ".#...", "#####",
            ],
        ),
        (
            '3',
            [
                "#####", "...#.", "..#..", "...#.", "....#", "#...#", ".###.",
            ],
        ),
        (
            '4',
            [
                "...#.", "..##.", ".#.#.", "#..#.", "#####", "...#.", "...#.",
            ],
        ),
        (
            '5',
            [
                "#####", "#....", "####.", "....#", "....#", "#...#", ".###.",
            ],
        ),
        (
            '6',
            [
                "..##.", ".#...", "#....", "####.", "#...#", "#...#", ".###.",
            ],
        ),
        (
            '7',
            [
                "#####", "....#", "...#.", "..#..", ".#...", ".#...", ".#...",
            ],
        ),
        (
            '8',
            [
                ".###.", "#...#", "#...#", ".###.", "#...#", "#...#", ".###.",
            ],
        ),
        (
            '9',
            [
                ".###.", "#...#", "#...#", ".####", "....#", "...#.", ".##..",
            ],
        ),
        (
            '.',
            [
                ".....", ".....", ".....", ".....", ".....", ".##..", ".##..",
            ],
        ),
        (
            ',',
            [
                ".....", ".....", ".....", ".....", ".##..", "..#..", ".#...",
            ],
        ),
        (
            ':',
            [
                ".....", ".##..", ".##..", ".....", ".##..", ".##..", ".....",
            ],
        ),
        (
            '-',
            [
                ".....", ".....", ".....", "#####", ".....", ".....", ".....",
            ],
        ),
        (
            '_',
            [
                ".....", ".....", ".....", ".....", ".....", ".....", "#####",
            ],
        ),
        (
            '/',
            [
                ".....", "....#", "...#.", "..#..", ".#...", "#....", ".....",
            ],
        ),
        (
            '(',
            [
                "...#.", "..#..", ".#...", ".#...", ".#...", "..#..", "...#.",
            ],
        ),
        (
            ')',
            [
                ".#...", "..#..", "...#.", "...#.", "...#.", "..#..", ".#...",
            ],
        ),
        (
            '%',
            [
                "##...", "##..#", "...#.", "..#..", ".#...", "#..##", "...##",
            ],
        ),
        (
            '?',
            [
                ".###.", "#...#", "....#", "...#.", "..#..", ".....", "..#..",
            ],
        ),
    ];

    /// Rows of `c` (upper-cased; unknown characters are blank).
    pub fn glyph(c: char) -> [u8; 7] {
        let c = c.to_ascii_uppercase();
        let mut rows = [0u8; 7];
        if let Some((_, g)) = GLYPHS.iter().find(|(k, _)| *k == c) {
            for (r, s) in g.iter().enumerate() {
                rows[r] = s.bytes().fold(0, |acc, b| (acc << 1) | (b == b'#') as u8);
            }
        }
        rows
    }
}
