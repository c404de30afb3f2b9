//! Learning-curve plots as PNG, with no plotting dependency: a small raster canvas, mean lines
//! with ±std bands, axes with numeric tick labels (a 3×5 digit font), and a minimal PNG encoder
//! (zlib "stored" blocks, CRC-32, Adler-32).

/// One curve: (x, mean, std) points and an RGB colour.
pub struct Series {
    pub points: Vec<(f64, f64, f64)>,
    pub color: [u8; 3],
}

pub const PALETTE: [[u8; 3]; 6] = [
    [31, 119, 180],
    [214, 39, 40],
    [44, 160, 44],
    [255, 127, 14],
    [148, 103, 189],
    [140, 86, 75],
];

struct Canvas {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Canvas {
    fn new(w: usize, h: usize) -> Self {
        Canvas {
            w,
            h,
            px: vec![255; w * h * 3],
        }
    }
    fn blend(&mut self, x: i64, y: i64, c: [u8; 3], alpha: f64) {
        if x < 0 || y < 0 || x as usize >= self.w || y as usize >= self.h {
            return;
        }
        let i = (y as usize * self.w + x as usize) * 3;
        for (p, &ck) in self.px[i..i + 3].iter_mut().zip(c.iter()) {
            *p = (*p as f64 * (1.0 - alpha) + ck as f64 * alpha).round() as u8;
        }
    }
    fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: [u8; 3]) {
        let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
        for i in 0..=n {
            let t = i as f64 / n as f64;
            let (x, y) = (x0 + t * (x1 - x0), y0 + t * (y1 - y0));
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                self.blend(x as i64 + dx, y as i64 + dy, c, 1.0);
            }
        }
    }
    fn text(&mut self, s: &str, x: i64, y: i64, scale: i64) {
        const GLYPHS: &[(char, [u8; 5])] = &[
            ('0', [7, 5, 5, 5, 7]),
            ('1', [2, 6, 2, 2, 7]),
            ('2', [7, 1, 7, 4, 7]),
            ('3', [7, 1, 7, 1, 7]),
            ('4', [5, 5, 7, 1, 1]),
            ('5', [7, 4, 7, 1, 7]),
            ('6', [7, 4, 7, 5, 7]),
            ('7', [7, 1, 1, 1, 1]),
            ('8', [7, 5, 7, 5, 7]),
            ('9', [7, 5, 7, 1, 7]),
            ('.', [0, 0, 0, 0, 2]),
            ('-', [0, 0, 7, 0, 0]),
            ('k', [4, 5, 6, 5, 5]),
        ];
        let mut cx = x;
        for ch in s.chars() {
            if let Some((_, rows)) = GLYPHS.iter().find(|(g, _)| *g == ch) {
                for (r, bits) in rows.iter().enumerate() {
                    for b in 0..3 {
                        if bits & (4 >> b) != 0 {
                            for sy in 0..scale {
                                for sx in 0..scale {
                                    self.blend(
                                        cx + b * scale + sx,
                                        y + r as i64 * scale + sy,
                                        [40, 40, 40],
                                        1.0,
                                    );
                                }
                            }
                        }
                    }
                }
            }
            cx += 4 * scale;
        }
    }
}

/// A tick value with as many decimals as the tick spacing `step` needs.
fn tick_label(v: f64, step: f64) -> String {
    if v.abs() >= 1000.0 && step >= 100.0 {
        format!("{}k", (v / 1000.0 * 10.0).round() / 10.0)
    } else {
        let decimals = match step {
            s if s >= 1.0 && s.fract() == 0.0 => 0,
            s if s >= 1.0 => 1,
            s => (-s.log10()).ceil() as usize,
        };
        format!("{v:.decimals$}")
    }
}

/// Render curves (x = updates, y = score) to PNG bytes.
pub fn render(series: &[Series], width: usize, height: usize) -> Vec<u8> {
    let mut c = Canvas::new(width, height);
    let (left, right, top, bottom) = (60.0, 15.0, 15.0, 35.0);
    let pts = series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, 0.0f64, f64::MIN);
    for &(x, m, s) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(m - s);
        y1 = y1.max(m + s);
    }
    if x0 >= x1 {
        x1 = x0 + 1.0;
    }
    if y1 <= y0 {
        y1 = y0 + 1.0;
    }
    let (pw, ph) = (width as f64 - left - right, height as f64 - top - bottom);
    let map = |x: f64, y: f64| {
        (
            left + (x - x0) / (x1 - x0) * pw,
            top + (1.0 - (y - y0) / (y1 - y0)) * ph,
        )
    };
    for s in series {
        // ±std band: fill each column between the interpolated band edges.
        for w in s.points.windows(2) {
            let ((xa, ma, sa), (xb, mb, sb)) = (w[0], w[1]);
            let (pa, pb) = (map(xa, 0.0).0 as i64, map(xb, 0.0).0 as i64);
            for px in pa..=pb.max(pa) {
                let t = if pb > pa {
                    (px - pa) as f64 / (pb - pa) as f64
                } else {
                    0.0
                };
                let (m, sd) = (ma + t * (mb - ma), sa + t * (sb - sa));
                let (ya, yb) = (map(0.0, m + sd).1 as i64, map(0.0, m - sd).1 as i64);
                for py in ya..=yb {
                    c.blend(px, py, s.color, 0.18);
                }
            }
        }
        for w in s.points.windows(2) {
            c.line(map(w[0].0, w[0].1), map(w[1].0, w[1].1), s.color);
        }
        if s.points.len() == 1 {
            let (x, y) = map(s.points[0].0, s.points[0].1);
            c.line((x - 3.0, y), (x + 3.0, y), s.color);
        }
    }
    let axis = [90, 90, 90];
    c.line((left, top), (left, top + ph), axis);
    c.line((left, top + ph), (left + pw, top + ph), axis);
    for k in 0..=4 {
        let f = k as f64 / 4.0;
        let (yv, xv) = (y0 + f * (y1 - y0), x0 + f * (x1 - x0));
        let (_, py) = map(x0, yv);
        c.line((left - 5.0, py), (left, py), axis);
        c.text(&tick_label(yv, (y1 - y0) / 4.0), 4, py as i64 - 5, 2);
        let (px, _) = map(xv, y0);
        c.line((px, top + ph), (px, top + ph + 5.0), axis);
        c.text(
            &tick_label(xv, (x1 - x0) / 4.0),
            px as i64 - 10,
            (top + ph + 10.0) as i64,
            2,
        );
    }
    encode_png(width, height, &c.px)
}

fn crc32(data: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// RGB8 pixels → PNG (zlib with uncompressed "stored" blocks: simple and always valid).
pub fn encode_png(w: usize, h: usize, rgb: &[u8]) -> Vec<u8> {
    let mut raw = Vec::with_capacity(h * (w * 3 + 1));
    for row in rgb.chunks(w * 3) {
        raw.push(0);
        raw.extend_from_slice(row);
    }
    let mut z = vec![0x78, 0x01];
    let blocks: Vec<&[u8]> = raw.chunks(65535).collect();
    for (i, block) in blocks.iter().enumerate() {
        z.push(u8::from(i + 1 == blocks.len()));
        let len = block.len() as u16;
        z.extend(len.to_le_bytes());
        z.extend((!len).to_le_bytes());
        z.extend_from_slice(block);
    }
    let (mut a, mut b) = (1u32, 0u32);
    for &byte in &raw {
        a = (a + byte as u32) % 65521;
        b = (b + a) % 65521;
    }
    z.extend(((b << 16) | a).to_be_bytes());
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut chunk = |kind: &[u8], data: &[u8]| {
        png.extend((data.len() as u32).to_be_bytes());
        let mut body = kind.to_vec();
        body.extend_from_slice(data);
        png.extend_from_slice(&body);
        png.extend(crc32(&body).to_be_bytes());
    };
    let mut ihdr = Vec::new();
    ihdr.extend((w as u32).to_be_bytes());
    ihdr.extend((h as u32).to_be_bytes());
    ihdr.extend([8, 2, 0, 0, 0]);
    chunk(b"IHDR", &ihdr);
    chunk(b"IDAT", &z);
    chunk(b"IEND", &[]);
    png
}
