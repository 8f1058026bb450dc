//! PNG plots (plotters, bitmap backend). Text needs a TrueType font: DejaVu Sans is loaded
//! from the system (or `$PROPNET_FONT`); without one, plots are drawn without labels and a
//! warning says so.

use crate::error::{HostError, Result};
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Registers a font once; `true` if text can be drawn.
fn font() -> bool {
    static OK: OnceLock<bool> = OnceLock::new();
    *OK.get_or_init(|| {
        let env = std::env::var("PROPNET_FONT").ok();
        let candidates = env.iter().map(String::as_str).chain(FONT_PATHS);
        for p in candidates {
            if let Ok(bytes) = std::fs::read(p) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        eprintln!("warning: no TrueType font found (set PROPNET_FONT); plots will have no text");
        false
    })
}

/// One named series of points, drawn as a line or as dots.
pub struct Series<'a> {
    /// Legend label.
    pub label: &'a str,
    /// Points.
    pub points: &'a [(f64, f64)],
    /// Dots instead of a line.
    pub dots: bool,
    /// Colour.
    pub color: RGBColor,
}

/// The chart frame every plot uses: margins, label areas (when text can be drawn) and the
/// title.
fn frame<'a, 'b>(
    root: &'a DrawingArea<BitMapBackend<'b>, plotters::coord::Shift>,
    title: &str,
    text: bool,
) -> ChartBuilder<'a, 'b, BitMapBackend<'b>> {
    let mut builder = ChartBuilder::on(root);
    builder
        .margin(15)
        .x_label_area_size(if text { 45 } else { 10 })
        .y_label_area_size(if text { 70 } else { 10 });
    if text {
        builder.caption(title, ("sans-serif", 24));
    }
    builder
}

/// Colours of a figure's series, in order.
pub const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];

/// Writes a grouped bar chart to `path` (PNG): per group (a condition), one bar per series
/// (a controller) of `(mean, spread)`, whiskers of ± spread, the series in a legend.
pub fn grouped_bar_plot(
    path: &Path,
    title: &str,
    y_label: &str,
    groups: &[String],
    series: &[(String, Vec<(f64, f64)>)],
) -> Result<()> {
    let err = |e: String| HostError::Input(format!("plot {}: {e}", path.display()));
    let text = font();
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let top = series
        .iter()
        .flat_map(|s| s.1.iter().map(|b| b.0 + b.1))
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max)
        .max(1e-9)
        * 1.15;
    let g = groups.len().max(1);
    let mut builder = frame(&root, title, text);
    let mut chart = builder
        .build_cartesian_2d(0f64..g as f64, 0f64..top)
        .map_err(|e| err(e.to_string()))?;
    if text {
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(2 * g + 1)
            .x_label_formatter(&|x: &f64| {
                let k = x.floor() as usize;
                if (x - k as f64 - 0.5).abs() < 1e-6 {
                    groups.get(k).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .y_desc(y_label)
            .draw()
            .map_err(|e| err(e.to_string()))?;
    }
    let w = 0.8 / series.len().max(1) as f64;
    for (k, (label, bars)) in series.iter().enumerate() {
        let color = PALETTE[k % PALETTE.len()];
        let x0 = |gi: usize| gi as f64 + 0.1 + k as f64 * w;
        chart
            .draw_series(bars.iter().enumerate().map(|(gi, b)| {
                Rectangle::new(
                    [(x0(gi) + 0.1 * w, 0.0), (x0(gi) + 0.9 * w, b.0)],
                    color.mix(0.8).filled(),
                )
            }))
            .map_err(|e| err(e.to_string()))?
            .label(label.as_str())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 10, y + 5)], color.filled()));
        chart
            .draw_series(bars.iter().enumerate().map(|(gi, b)| {
                let x = x0(gi) + 0.5 * w;
                PathElement::new(
                    vec![(x, (b.0 - b.1).max(0.0)), (x, b.0 + b.1)],
                    BLACK.stroke_width(2),
                )
            }))
            .map_err(|e| err(e.to_string()))?;
    }
    if text {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(|e| err(e.to_string()))?;
    }
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}

/// Writes an x-y plot to `path` (PNG), with optional log-scale y.
pub fn xy_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series<'_>],
    log_y: bool,
) -> Result<()> {
    let err = |e: String| HostError::Input(format!("plot {}: {e}", path.display()));
    let text = font();
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let pts = series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in pts {
        if x.is_finite() && y.is_finite() && (!log_y || y > 0.0) {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if x0 > x1 {
        return Err(err("no finite points".into()));
    }
    if x1 == x0 {
        x1 = x0 + 1.0;
    }
    if y1 == y0 {
        y1 = y0 + 1.0;
    }
    let pad = (y1 - y0) * 0.05;
    let mut builder = frame(&root, title, text);
    macro_rules! draw {
        ($chart:expr) => {{
            let mut chart = $chart;
            if text {
                chart
                    .configure_mesh()
                    .x_desc(x_label)
                    .y_desc(y_label)
                    .y_label_formatter(&|v: &f64| {
                        if log_y {
                            format!("{v:.0e}")
                        } else {
                            format!("{v:.1}")
                        }
                    })
                    .draw()
                    .map_err(|e| err(e.to_string()))?;
            } else {
                chart
                    .configure_mesh()
                    .disable_x_mesh()
                    .disable_y_mesh()
                    .x_labels(0)
                    .y_labels(0)
                    .draw()
                    .map_err(|e| err(e.to_string()))?;
            }
            for s in series {
                let c = s.color;
                let pts: Vec<(f64, f64)> = s
                    .points
                    .iter()
                    .copied()
                    .filter(|p| p.0.is_finite() && p.1.is_finite() && (!log_y || p.1 > 0.0))
                    .collect();
                let anno = if s.dots {
                    chart
                        .draw_series(pts.iter().map(|&p| Circle::new(p, 3, c.filled())))
                        .map_err(|e| err(e.to_string()))?
                } else {
                    chart
                        .draw_series(LineSeries::new(pts, c.stroke_width(2)))
                        .map_err(|e| err(e.to_string()))?
                };
                if text {
                    anno.label(s.label).legend(move |(x, y)| {
                        Rectangle::new([(x, y - 4), (x + 16, y + 4)], c.filled())
                    });
                }
            }
            if text {
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .draw()
                    .map_err(|e| err(e.to_string()))?;
            }
        }};
    }
    if log_y {
        draw!(builder
            .build_cartesian_2d(x0..x1, (y0 / 1.5..y1 * 1.5).log_scale())
            .map_err(|e| err(e.to_string()))?);
    } else {
        draw!(builder
            .build_cartesian_2d(x0..x1, y0 - pad..y1 + pad)
            .map_err(|e| err(e.to_string()))?);
    }
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}

/// Ball positions of the ground-truth cradle over `steps` steps from each angle, one
/// colour per angle, as an animated GIF (every 20th step).
pub fn cradle_gif(path: &Path, angles: &[(&str, f64)], steps: usize) -> Result<()> {
    use propnet_tasks::{Cradle, CradleParams};
    let text = font();
    let p = CradleParams::default();
    let frames: Vec<Vec<Vec<[f64; 2]>>> = angles
        .iter()
        .map(|(_, deg)| {
            let mut c = Cradle::new(p, *deg);
            (0..steps)
                .map(|_| {
                    c.step();
                    c.positions()
                })
                .collect()
        })
        .collect();
    let root = BitMapBackend::gif(path, (480, 320), 40)
        .map_err(|e| HostError::Input(format!("{}: {e}", path.display())))?
        .into_drawing_area();
    let colors = [BLUE, RED, GREEN, BLACK];
    let err = |e: DrawingAreaErrorKind<_>| HostError::Input(format!("{}: {e}", path.display()));
    for t in (0..steps).step_by(20) {
        root.fill(&WHITE).map_err(err)?;
        let mut chart = ChartBuilder::on(&root)
            .margin(10)
            .build_cartesian_2d(-420f64..320f64, -420f64..160f64)
            .map_err(err)?;
        for (k, frames) in frames.iter().enumerate() {
            let col = colors[k % colors.len()];
            for (b, q) in frames[t].iter().enumerate() {
                let a = [p.anchor_x0 + p.spacing * b as f64, p.anchor_y];
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(a[0], a[1]), (q[0], q[1])],
                        col.mix(0.4),
                    )))
                    .map_err(err)?;
                chart
                    .draw_series(std::iter::once(Circle::new(
                        (q[0], q[1]),
                        12,
                        col.mix(0.6).filled(),
                    )))
                    .map_err(err)?;
            }
        }
        if text {
            let label: Vec<String> = angles
                .iter()
                .map(|(l, d)| format!("{l}: {d:.1} deg"))
                .collect();
            root.draw(&Text::new(
                format!("step {t}   {}", label.join("   ")),
                (10, 10),
                ("sans-serif", 14).into_font(),
            ))
            .map_err(err)?;
        }
        root.present().map_err(err)?;
    }
    Ok(())
}

/// An animated GIF of a rope episode: the masses (dots, joined) at every step, the goal
/// (crosses) and the cylinders.
pub fn rope_gif(
    path: &Path,
    frames: &[Vec<[f64; 2]>],
    goal: &[[f64; 2]],
    cylinders: &[[f64; 2]; 2],
    radii: &[f64; 2],
) -> Result<()> {
    let text = font();
    let root = BitMapBackend::gif(path, (400, 400), 80)
        .map_err(|e| HostError::Input(format!("{}: {e}", path.display())))?
        .into_drawing_area();
    let err = |e: DrawingAreaErrorKind<_>| HostError::Input(format!("{}: {e}", path.display()));
    for (t, f) in frames.iter().enumerate() {
        root.fill(&WHITE).map_err(err)?;
        let mut chart = ChartBuilder::on(&root)
            .margin(10)
            .build_cartesian_2d(50f64..550f64, 50f64..550f64)
            .map_err(err)?;
        for (c, r) in cylinders.iter().zip(radii) {
            // 500 units over ~380 pixels.
            let px = (*r * 380.0 / 500.0) as i32;
            chart
                .draw_series(std::iter::once(Circle::new(
                    (c[0], c[1]),
                    px,
                    BLACK.mix(0.3).filled(),
                )))
                .map_err(err)?;
        }
        chart
            .draw_series(goal.iter().map(|g| Cross::new((g[0], g[1]), 4, RED)))
            .map_err(err)?;
        chart
            .draw_series(std::iter::once(PathElement::new(
                f.iter().map(|q| (q[0], q[1])).collect::<Vec<_>>(),
                BLUE,
            )))
            .map_err(err)?;
        chart
            .draw_series(
                f.iter()
                    .map(|q| Circle::new((q[0], q[1]), 3, BLUE.filled())),
            )
            .map_err(err)?;
        if text {
            root.draw(&Text::new(
                format!("step {}", t + 1),
                (10, 10),
                ("sans-serif", 14).into_font(),
            ))
            .map_err(err)?;
        }
        root.present().map_err(err)?;
    }
    Ok(())
}

/// An animation of box pushing: every box centre per frame (blue), the goal's boxes (red
/// crosses) and the pusher (a vertical line at its x); `frames[t]` and `pusher[t]` are
/// step `t`.
pub fn box_gif(
    path: &Path,
    frames: &[Vec<[f32; 2]>],
    pusher: &[f32],
    goal: &[[f64; 2]],
) -> Result<()> {
    let text = font();
    let root = BitMapBackend::gif(path, (500, 250), 100)
        .map_err(|e| HostError::Input(format!("{}: {e}", path.display())))?
        .into_drawing_area();
    let err = |e: DrawingAreaErrorKind<_>| HostError::Input(format!("{}: {e}", path.display()));
    for (t, f) in frames.iter().enumerate() {
        root.fill(&WHITE).map_err(err)?;
        let mut chart = ChartBuilder::on(&root)
            .margin(10)
            .build_cartesian_2d(-450f64..550f64, 0f64..260f64)
            .map_err(err)?;
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(-450.0, 10.0), (550.0, 10.0)],
                BLACK,
            )))
            .map_err(err)?;
        chart
            .draw_series(goal.iter().map(|g| Cross::new((g[0], g[1]), 4, RED)))
            .map_err(err)?;
        // Boxes are 30 wide: ~7 pixels at 480 pixels for 1000 units.
        chart
            .draw_series(
                f.iter()
                    .map(|q| Circle::new((q[0] as f64, q[1] as f64), 7, BLUE.mix(0.6).filled())),
            )
            .map_err(err)?;
        if let Some(&x) = pusher.get(t) {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(x as f64, 10.0), (x as f64, 250.0)],
                    BLACK.stroke_width(3),
                )))
                .map_err(err)?;
        }
        if text {
            root.draw(&Text::new(
                format!("step {}", t + 1),
                (10, 10),
                ("sans-serif", 14).into_font(),
            ))
            .map_err(err)?;
        }
        root.present().map_err(err)?;
    }
    Ok(())
}
