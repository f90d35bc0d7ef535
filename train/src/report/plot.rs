//! Line plots with error bars, as SVG text and as PNG pixels (used for loss curves and Figure-12-style
//! MSE-vs-step ablation plots).

use image::{Rgb, RgbImage};

/// One line of a plot.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// `(x, y, error)` points; `error` is drawn as a ±bar (0 for none).
    pub points: Vec<(f64, f64, f64)>,
}

/// A plot: axes, title and series.
#[derive(Debug, Clone, PartialEq)]
pub struct Plot {
    /// Title above the plot.
    pub title: String,
    /// X axis label.
    pub x_label: String,
    /// Y axis label.
    pub y_label: String,
    /// The lines.
    pub series: Vec<Series>,
    /// Log-scale y axis (for loss curves); non-positive values are dropped.
    pub log_y: bool,
}

const COLORS: [[u8; 3]; 6] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
];
const W: f64 = 720.0;
const H: f64 = 450.0;
const LEFT: f64 = 80.0;
const RIGHT: f64 = 20.0;
const TOP: f64 = 40.0;
const BOTTOM: f64 = 60.0;

struct Frame {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    log_y: bool,
}

impl Frame {
    fn ty(&self, y: f64) -> f64 {
        if self.log_y { y.log10() } else { y }
    }
    fn px(&self, x: f64) -> f64 {
        LEFT + (x - self.x0) / (self.x1 - self.x0) * (W - LEFT - RIGHT)
    }
    fn py(&self, y: f64) -> f64 {
        let v = self.ty(y);
        H - BOTTOM - (v - self.y0) / (self.y1 - self.y0) * (H - TOP - BOTTOM)
    }
}

fn nice_ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    let span = (hi - lo).max(1e-12);
    let raw = span / n as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| span / s <= n as f64)
        .unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + step * 1e-9 {
        out.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        t += step;
    }
    out
}

fn fmt_tick(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{v:.1e}")
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else {
        let s = format!("{v:.4}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

impl Plot {
    fn frame(&self) -> Frame {
        let pts = self.series.iter().flat_map(|s| s.points.iter());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(x, y, e) in pts {
            if !x.is_finite() || !y.is_finite() || (self.log_y && y <= 0.0) {
                continue;
            }
            x0 = x0.min(x);
            x1 = x1.max(x);
            let (lo, hi) = (y - e.abs(), y + e.abs());
            let lo = if self.log_y && lo <= 0.0 { y } else { lo };
            let (lo, hi) = if self.log_y {
                (lo.log10(), hi.log10())
            } else {
                (lo, hi)
            };
            y0 = y0.min(lo);
            y1 = y1.max(hi);
        }
        if x0 > x1 {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        if x1 - x0 < 1e-12 {
            x0 -= 0.5;
            x1 += 0.5;
        }
        if y1 - y0 < 1e-12 {
            y0 -= 0.5;
            y1 += 0.5;
        }
        let pad = (y1 - y0) * 0.05;
        let y0 = if !self.log_y && y0 >= 0.0 && y0 - pad < 0.0 {
            0.0
        } else {
            y0 - pad
        };
        Frame {
            x0,
            x1,
            y0,
            y1: y1 + pad,
            log_y: self.log_y,
        }
    }

    fn y_ticks(&self, f: &Frame) -> Vec<(f64, String)> {
        nice_ticks(f.y0, f.y1, 6)
            .into_iter()
            .map(|t| {
                if f.log_y {
                    (10f64.powf(t), fmt_tick(10f64.powf(t)))
                } else {
                    (t, fmt_tick(t))
                }
            })
            .collect()
    }

    fn visible<'a>(&self, s: &'a Series) -> Vec<&'a (f64, f64, f64)> {
        s.points
            .iter()
            .filter(|(x, y, _)| x.is_finite() && y.is_finite() && (!self.log_y || *y > 0.0))
            .collect()
    }

    /// The plot as an SVG document.
    pub fn to_svg(&self) -> String {
        let f = self.frame();
        let mut s = format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{W}\" height=\"{H}\" viewBox=\"0 0 {W} {H}\" font-family=\"sans-serif\" font-size=\"12\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
        );
        s += &format!(
            "<text x=\"{}\" y=\"24\" text-anchor=\"middle\" font-size=\"15\">{}</text>\n",
            W / 2.0,
            esc(&self.title)
        );
        let (l, r, t, b) = (LEFT, W - RIGHT, TOP, H - BOTTOM);
        s += &format!(
            "<rect x=\"{l}\" y=\"{t}\" width=\"{}\" height=\"{}\" fill=\"none\" stroke=\"black\"/>\n",
            r - l,
            b - t
        );
        for tx in nice_ticks(f.x0, f.x1, 8) {
            let x = f.px(tx);
            s += &format!(
                "<line x1=\"{x:.1}\" y1=\"{b}\" x2=\"{x:.1}\" y2=\"{}\" stroke=\"black\"/><text x=\"{x:.1}\" y=\"{}\" text-anchor=\"middle\">{}</text>\n",
                b + 5.0,
                b + 18.0,
                fmt_tick(tx)
            );
        }
        for (ty, label) in self.y_ticks(&f) {
            let y = f.py(ty);
            s += &format!(
                "<line x1=\"{}\" y1=\"{y:.1}\" x2=\"{l}\" y2=\"{y:.1}\" stroke=\"black\"/><line x1=\"{l}\" y1=\"{y:.1}\" x2=\"{r}\" y2=\"{y:.1}\" stroke=\"#ddd\"/><text x=\"{}\" y=\"{:.1}\" text-anchor=\"end\">{label}</text>\n",
                l - 5.0,
                l - 8.0,
                y + 4.0
            );
        }
        s += &format!(
            "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{}</text>\n",
            (l + r) / 2.0,
            H - 15.0,
            esc(&self.x_label)
        );
        s += &format!(
            "<text x=\"18\" y=\"{}\" text-anchor=\"middle\" transform=\"rotate(-90 18 {})\">{}</text>\n",
            (t + b) / 2.0,
            (t + b) / 2.0,
            esc(&self.y_label)
        );
        for (i, series) in self.series.iter().enumerate() {
            let c = COLORS[i % COLORS.len()];
            let color = format!("rgb({},{},{})", c[0], c[1], c[2]);
            let pts = self.visible(series);
            let path: Vec<String> = pts
                .iter()
                .map(|(x, y, _)| format!("{:.1},{:.1}", f.px(*x), f.py(*y)))
                .collect();
            s += &format!(
                "<polyline fill=\"none\" stroke=\"{color}\" stroke-width=\"2\" points=\"{}\"/>\n",
                path.join(" ")
            );
            for (x, y, e) in pts {
                let (px, py) = (f.px(*x), f.py(*y));
                if *e > 0.0 {
                    let lo = if f.log_y && y - e <= 0.0 { *y } else { y - e };
                    let (ya, yb) = (f.py(lo), f.py(y + e));
                    s += &format!(
                        "<line x1=\"{px:.1}\" y1=\"{ya:.1}\" x2=\"{px:.1}\" y2=\"{yb:.1}\" stroke=\"{color}\"/><line x1=\"{:.1}\" y1=\"{ya:.1}\" x2=\"{:.1}\" y2=\"{ya:.1}\" stroke=\"{color}\"/><line x1=\"{:.1}\" y1=\"{yb:.1}\" x2=\"{:.1}\" y2=\"{yb:.1}\" stroke=\"{color}\"/>\n",
                        px - 4.0,
                        px + 4.0,
                        px - 4.0,
                        px + 4.0
                    );
                }
                s += &format!("<circle cx=\"{px:.1}\" cy=\"{py:.1}\" r=\"3\" fill=\"{color}\"/>\n");
            }
            let ly = t + 16.0 + 18.0 * i as f64;
            s += &format!(
                "<rect x=\"{}\" y=\"{}\" width=\"14\" height=\"4\" fill=\"{color}\"/><text x=\"{}\" y=\"{}\">{}</text>\n",
                r - 150.0,
                ly - 4.0,
                r - 130.0,
                ly,
                esc(&series.label)
            );
        }
        s += "</svg>\n";
        s
    }

    /// Writes the plot as `<stem>.png` and `<stem>.svg` beside each other (each atomically), returning both
    /// paths.
    pub fn write(
        &self,
        stem: &std::path::Path,
    ) -> std::io::Result<(std::path::PathBuf, std::path::PathBuf)> {
        let (png, svg) = (stem.with_extension("png"), stem.with_extension("svg"));
        let mut bytes = Vec::new();
        self.to_png()
            .write_to(
                &mut std::io::Cursor::new(&mut bytes),
                image::ImageFormat::Png,
            )
            .map_err(std::io::Error::other)?;
        avdc_checkpoints::atomic::write_atomic(&png, &bytes)?;
        avdc_checkpoints::atomic::write_atomic(&svg, self.to_svg().as_bytes())?;
        Ok((png, svg))
    }

    /// The plot rendered to pixels (720×450).
    pub fn to_png(&self) -> RgbImage {
        let f = self.frame();
        let mut img = RgbImage::from_pixel(W as u32, H as u32, Rgb([255, 255, 255]));
        let black = [0, 0, 0];
        let grey = [221, 221, 221];
        let (l, r, t, b) = (LEFT, W - RIGHT, TOP, H - BOTTOM);
        text(&mut img, &self.title, W / 2.0, 14.0, black, Align::Center);
        for (ty, label) in self.y_ticks(&f) {
            let y = f.py(ty);
            line(&mut img, l, y, r, y, grey, 1);
            line(&mut img, l - 5.0, y, l, y, black, 1);
            text(&mut img, &label, l - 8.0, y - 4.0, black, Align::Right);
        }
        for tx in nice_ticks(f.x0, f.x1, 8) {
            let x = f.px(tx);
            line(&mut img, x, b, x, b + 5.0, black, 1);
            text(&mut img, &fmt_tick(tx), x, b + 9.0, black, Align::Center);
        }
        for (x0, y0, x1, y1) in [(l, t, r, t), (r, t, r, b), (r, b, l, b), (l, b, l, t)] {
            line(&mut img, x0, y0, x1, y1, black, 1);
        }
        text(
            &mut img,
            &self.x_label,
            (l + r) / 2.0,
            H - 24.0,
            black,
            Align::Center,
        );
        text(&mut img, &self.y_label, 6.0, t - 16.0, black, Align::Left);
        for (i, series) in self.series.iter().enumerate() {
            let c = COLORS[i % COLORS.len()];
            let pts = self.visible(series);
            for w in pts.windows(2) {
                line(
                    &mut img,
                    f.px(w[0].0),
                    f.py(w[0].1),
                    f.px(w[1].0),
                    f.py(w[1].1),
                    c,
                    2,
                );
            }
            for (x, y, e) in pts {
                let (px, py) = (f.px(*x), f.py(*y));
                if *e > 0.0 {
                    let lo = if f.log_y && y - e <= 0.0 { *y } else { y - e };
                    let (ya, yb) = (f.py(lo), f.py(y + e));
                    line(&mut img, px, ya, px, yb, c, 1);
                    line(&mut img, px - 4.0, ya, px + 4.0, ya, c, 1);
                    line(&mut img, px - 4.0, yb, px + 4.0, yb, c, 1);
                }
                dot(&mut img, px, py, 3.0, c);
            }
            let ly = t + 12.0 + 16.0 * i as f64;
            line(&mut img, r - 150.0, ly, r - 136.0, ly, c, 3);
            text(
                &mut img,
                &series.label,
                r - 130.0,
                ly - 4.0,
                black,
                Align::Left,
            );
        }
        img
    }
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, Rgb(c));
    }
}

fn line(img: &mut RgbImage, x0: f64, y0: f64, x1: f64, y1: f64, c: [u8; 3], width: i64) {
    let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
    for i in 0..=n {
        let a = i as f64 / n as f64;
        let (x, y) = (x0 + (x1 - x0) * a, y0 + (y1 - y0) * a);
        for dx in 0..width {
            for dy in 0..width {
                put(
                    img,
                    x.round() as i64 + dx - width / 2,
                    y.round() as i64 + dy - width / 2,
                    c,
                );
            }
        }
    }
}

fn dot(img: &mut RgbImage, cx: f64, cy: f64, r: f64, c: [u8; 3]) {
    let ri = r.ceil() as i64;
    for dy in -ri..=ri {
        for dx in -ri..=ri {
            if (dx * dx + dy * dy) as f64 <= r * r {
                put(img, cx.round() as i64 + dx, cy.round() as i64 + dy, c);
            }
        }
    }
}

enum Align {
    Left,
    Center,
    Right,
}

fn text(img: &mut RgbImage, s: &str, x: f64, y: f64, c: [u8; 3], align: Align) {
    use font8x8::UnicodeFonts;
    let width = 8.0 * s.chars().count() as f64;
    let x0 = match align {
        Align::Left => x,
        Align::Center => x - width / 2.0,
        Align::Right => x - width,
    };
    for (i, ch) in s.chars().enumerate() {
        let glyph = font8x8::BASIC_FONTS.get(ch).unwrap_or([0; 8]);
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..8 {
                if bits & (1 << col) != 0 {
                    put(
                        img,
                        (x0 + 8.0 * i as f64).round() as i64 + col,
                        y.round() as i64 + row as i64,
                        c,
                    );
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plot() -> Plot {
        Plot {
            title: "last-frame MSE".into(),
            x_label: "step".into(),
            y_label: "MSE".into(),
            series: vec![
                Series {
                    label: "cat_c".into(),
                    points: vec![(0.0, 0.1, 0.01), (100.0, 0.05, 0.005)],
                },
                Series {
                    label: "cat_t".into(),
                    points: vec![(0.0, 0.1, 0.01), (100.0, 0.08, 0.004)],
                },
            ],
            log_y: false,
        }
    }

    #[test]
    fn svg_has_one_polyline_per_series_and_error_bars() {
        let svg = plot().to_svg();
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert_eq!(svg.matches("<circle").count(), 4);
        assert!(svg.contains(">cat_c<") && svg.contains(">cat_t<"));
        assert!(svg.contains(">step<") && svg.contains(">MSE<"));
    }

    #[test]
    fn png_draws_both_series_colours() {
        let img = plot().to_png();
        let has = |c: [u8; 3]| img.pixels().any(|p| p.0 == c);
        assert!(has(COLORS[0]) && has(COLORS[1]));
        assert_eq!((img.width(), img.height()), (720, 450));
    }

    #[test]
    fn ticks_are_round_numbers() {
        assert_eq!(
            nice_ticks(0.0, 1.0, 5),
            vec![0.0, 0.2, 0.4, 0.6000000000000001, 0.8, 1.0]
        );
        assert_eq!(fmt_tick(0.6000000000000001), "0.6");
        assert_eq!(fmt_tick(2500.0), "2500");
    }
}
