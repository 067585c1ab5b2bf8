//! The match picture: both images side by side at a common height under a caption bar,
//! keypoints as dots, matches as anti-aliased lines coloured by score (red → yellow → green),
//! the strongest drawn last.
//!
//! Drawn here in a few hundred lines (a distance-based anti-aliased line, discs, a 5×7
//! bitmap font) rather than with imageproc and ab_glyph: those bring a dozen crates and a
//! font file to ship for a caption of digits and capitals.

use image::{Rgb, RgbImage};

use crate::matcher::Matches;

/// What the caption says.
#[derive(Clone, Debug, Default)]
pub struct Caption {
    /// The images' names (upper-cased in the bitmap font).
    pub names: [String; 2],
    /// Layers run.
    pub stop_layer: usize,
    /// Layers of the model.
    pub n_layers: usize,
    /// Keypoints per image.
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
            let g = font::glyph(ch);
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

/// Draws the picture: `images` side by side, `keypoints` (pixels of each image) as dots and
/// `matches` (indices into them) coloured by `scores`.
pub fn render(
    images: [&RgbImage; 2],
    keypoints: [&[[f32; 2]]; 2],
    matches: &[[u32; 2]],
    scores: &[f32],
    cap: &Caption,
) -> RgbImage {
    let kpts = keypoints;
    let h = images[0].height().min(images[1].height()).min(MAX_HEIGHT);
    let shown = [resized(images[0], h), resized(images[1], h)];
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
        for &p in k.iter() {
            cv.disc(at(i, p), 1.2, [120.0, 190.0, 255.0], 0.55);
        }
    }
    let mut order: Vec<usize> = (0..matches.len()).collect();
    order.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]));
    for &n in &order {
        let [i, j] = matches[n];
        let (a, b) = (at(0, kpts[0][i as usize]), at(1, kpts[1][j as usize]));
        let c = ramp(scores[n]);
        cv.line(a, b, 1.0, c, 0.45);
        cv.disc(a, 2.0, c, 1.0);
        cv.disc(b, 2.0, c, 1.0);
    }
    // Caption: names, counts, and the colour ramp.
    let white = [235.0, 235.0, 235.0];
    let grey = [160.0, 160.0, 170.0];
    let mut x = 10;
    x += cv.text(x, 8, &format!("{} MATCHES", matches.len()), 3, white);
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

/// [`render`] for a [`Matches`] result, encoded as PNG.
pub fn render_png(
    images: [&RgbImage; 2],
    keypoints: [&[[f32; 2]]; 2],
    m: &Matches,
    cap: &Caption,
) -> crate::error::Result<Vec<u8>> {
    let picture = render(images, keypoints, &m.matches, &m.scores, cap);
    let mut bytes = Vec::new();
    picture
        .write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .map_err(|e| crate::error::Error::InvalidInput(format!("encoding the picture: {e}")))?;
    Ok(bytes)
}

/// A 5×7 bitmap font (uppercase, digits and some punctuation), one byte per row, bit 4 =
/// leftmost column.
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
