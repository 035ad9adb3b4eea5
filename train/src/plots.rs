//! PNG figures of a run and a sweep, drawn with `plotters` into an RGB buffer and
//! encoded with `image`. Text uses the DejaVu Sans font shipped in `assets/`, so
//! figures look the same on every machine.

use crate::data::A;
use crate::error::{DrawError, TrainError};
use crate::trainer::EpochRecord;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};
use raid_schemas::run::{RetrievalDiagnostics, SimilarityDecile, SimilarityDistribution};
use std::sync::Once;

/// Names of the action dimensions, in order.
pub const ACTION_NAMES: [&str; A] = ["dx", "dy", "dz", "dθx", "dθy", "dθz", "grip"];

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// An upright RGB frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// width x height x 3 bytes, top row first.
    pub rgb: Vec<u8>,
}

/// One row of the transitions figure.
#[derive(Debug, Clone)]
pub struct TransitionRow {
    /// Caption (episode, step).
    pub title: String,
    /// Frame t (`None`: not in the store).
    pub frame_t: Option<Frame>,
    /// Frame t+1.
    pub frame_next: Option<Frame>,
    /// Predicted z-scored action.
    pub predicted: [f32; A],
    /// Ground-truth z-scored action.
    pub truth: [f32; A],
}

/// One line of the sweep figure: mean ± sd of val MSE at each N.
#[derive(Debug, Clone)]
pub struct SweepLine {
    /// Legend, e.g. `raid (honest)`.
    pub label: String,
    /// (N, mean, sd) points.
    pub points: Vec<(f64, f64, f64)>,
    /// Dashed line (the leaky paper protocol).
    pub dashed: bool,
}

/// The error for drawing `file` failing (reported by [`canvas`]).
fn draw_err(file: &str) -> impl Fn(DrawError) -> TrainError + '_ {
    move |e| TrainError::PlotDraw {
        file: file.into(),
        error: Box::new(e),
    }
}

/// Draws into a `w` x `h` white canvas and returns the RGB buffer.
fn canvas(
    file: &str,
    w: u32,
    h: u32,
    draw: impl FnOnce(&DrawingArea<BitMapBackend, Shift>) -> Result<(), DrawError>,
) -> Result<Vec<u8>, TrainError> {
    REGISTER.call_once(|| {
        let _ = register_font("sans-serif", FontStyle::Normal, FONT);
    });
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        draw(&root).map_err(draw_err(file))?;
        root.present().map_err(draw_err(file))?;
    }
    Ok(buf)
}

fn png(file: &str, w: u32, h: u32, rgb: Vec<u8>) -> Result<Vec<u8>, TrainError> {
    let img = image::RgbImage::from_raw(w, h, rgb)
        .ok_or_else(|| TrainError::PlotBuffer { file: file.into() })?;
    let mut out = Vec::new();
    image::DynamicImage::ImageRgb8(img)
        .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .map_err(|e| TrainError::PlotEncode {
            file: file.into(),
            error: Box::new(e),
        })?;
    Ok(out)
}

/// A chart of this module: f64 x f64 on the bitmap backend.
type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Top of a y axis starting at 0: the largest finite value (at least 1e-3) times
/// `headroom`.
fn y_top(values: impl IntoIterator<Item = f64>, headroom: f64) -> f64 {
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max)
        .max(1e-3)
        * headroom
}

/// A captioned chart over the whole canvas with room for axis labels.
fn titled_chart<'a, 'b>(
    root: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    title: &str,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
) -> Result<Chart<'a, 'b>, DrawError> {
    ChartBuilder::on(root)
        .caption(title, ("sans-serif", 20))
        .margin(14)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x, y)
}

/// The legend box, upper right.
fn draw_legend<'a, 'b: 'a>(chart: &mut Chart<'a, 'b>, font: u32) -> Result<(), DrawError> {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font(("sans-serif", font))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
}

/// Axis label at the middle of dimension bar i: its name.
fn dim_label(x: &f64) -> String {
    let i = (x - 0.5).round();
    if (x - 0.5 - i).abs() < 1e-6 && (0.0..A as f64).contains(&i) {
        ACTION_NAMES[i as usize].to_string()
    } else {
        String::new()
    }
}

/// `loss.png`: training loss and validation MSE per epoch, best epoch marked.
pub fn loss_curves(
    title: &str,
    curves: &[EpochRecord],
    best_epoch: usize,
) -> Result<Vec<u8>, TrainError> {
    let (w, h) = (900, 540);
    let file = "loss.png";
    let buf = canvas(file, w, h, |root| {
        root.fill(&WHITE)?;
        let n = curves.len().max(2) as f64;
        let ymax = y_top(curves.iter().flat_map(|r| [r.train_mse, r.val_mse]), 1.08);
        let mut chart = titled_chart(root, title, 1f64..n, 0f64..ymax)?;
        chart
            .configure_mesh()
            .x_desc("epoch")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_desc("MSE (z-scored actions)")
            .label_style(("sans-serif", 14))
            .draw()?;
        let series = [
            (
                "train loss",
                BLUE,
                curves
                    .iter()
                    .map(|r| (r.epoch as f64, r.train_mse))
                    .collect::<Vec<_>>(),
            ),
            (
                "val MSE",
                RED,
                curves.iter().map(|r| (r.epoch as f64, r.val_mse)).collect(),
            ),
        ];
        for (label, color, pts) in series {
            chart
                .draw_series(LineSeries::new(pts, color.stroke_width(2)))?
                .label(label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        if let Some(b) = curves.iter().find(|r| r.epoch == best_epoch) {
            chart
                .draw_series(std::iter::once(Circle::new(
                    (b.epoch as f64, b.val_mse),
                    5,
                    RED.filled(),
                )))?
                .label(format!("best epoch {} (val {:.4})", b.epoch, b.val_mse))
                .legend(|(x, y)| Circle::new((x + 10, y), 5, RED.filled()));
        }
        draw_legend(&mut chart, 14)?;
        Ok(())
    })?;
    png(file, w, h, buf)
}

/// `val_mse_per_dim.png`: validation MSE of each action dimension at the best epoch.
pub fn per_dim_bars(title: &str, per_dim: &[f64]) -> Result<Vec<u8>, TrainError> {
    let (w, h) = (800, 480);
    let file = "val_mse_per_dim.png";
    let buf = canvas(file, w, h, |root| {
        root.fill(&WHITE)?;
        let ymax = y_top(per_dim.iter().copied(), 1.15);
        let mut chart = titled_chart(root, title, 0f64..A as f64, 0f64..ymax)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(A * 2 + 1)
            .x_label_formatter(&dim_label)
            .y_desc("val MSE (z-scored)")
            .label_style(("sans-serif", 14))
            .draw()?;
        chart.draw_series(per_dim.iter().enumerate().map(|(i, v)| {
            Rectangle::new(
                [(i as f64 + 0.15, 0.0), (i as f64 + 0.85, *v)],
                BLUE.mix(0.7).filled(),
            )
        }))?;
        chart.draw_series(per_dim.iter().enumerate().map(|(i, v)| {
            Text::new(
                format!("{v:.3}"),
                (i as f64 + 0.2, *v + ymax * 0.02),
                ("sans-serif", 13),
            )
        }))?;
        Ok(())
    })?;
    png(file, w, h, buf)
}

/// Side of a frame thumbnail in the transitions figure.
const THUMB: usize = 128;
/// Height of one row of the transitions figure.
const ROW_H: usize = 150;

/// `transitions.png`: per row, frame t, frame t+1 and bars of the predicted vs
/// ground-truth z-scored action.
pub fn transitions(title: &str, rows: &[TransitionRow]) -> Result<Vec<u8>, TrainError> {
    let file = "transitions.png";
    let head = 40usize;
    let (w, h) = (1000usize, head + ROW_H * rows.len().max(1));
    let left = 2 * THUMB + 30;
    let mut buf = canvas(file, w as u32, h as u32, |root| {
        root.fill(&WHITE)?;
        root.draw(&Text::new(title.to_string(), (10, 10), ("sans-serif", 18)))?;
        for (i, row) in rows.iter().enumerate() {
            let y0 = (head + i * ROW_H) as i32;
            let area = root.clone().shrink((0, y0), (w as u32, ROW_H as u32));
            let (frames, bars) = area.split_horizontally(left as u32);
            draw_caption_and_gaps(&frames, row)?;
            draw_action_bars(&bars, row, i == 0)?;
        }
        Ok(())
    })?;
    for (i, row) in rows.iter().enumerate() {
        let y0 = head + i * ROW_H + 18;
        for (j, f) in [&row.frame_t, &row.frame_next].iter().enumerate() {
            if let Some(f) = f {
                blit(&mut buf, w, f, 10 + j * (THUMB + 10), y0);
            }
        }
    }
    png(file, w as u32, h as u32, buf)
}

/// A row's caption, and a grey box where a frame is not in the store (the frames
/// that are get copied in after drawing, by [`blit`]).
fn draw_caption_and_gaps(
    area: &DrawingArea<BitMapBackend, Shift>,
    row: &TransitionRow,
) -> Result<(), DrawError> {
    area.draw(&Text::new(row.title.clone(), (10, 2), ("sans-serif", 12)))?;
    for (j, f) in [&row.frame_t, &row.frame_next].iter().enumerate() {
        if f.is_none() {
            let x = (10 + j * (THUMB + 10)) as i32;
            area.draw(&Rectangle::new(
                [(x, 18), (x + THUMB as i32, 18 + THUMB as i32)],
                RGBColor(200, 200, 200).filled(),
            ))?;
            area.draw(&Text::new(
                "frame not in store",
                (x + 8, 70),
                ("sans-serif", 12),
            ))?;
        }
    }
    Ok(())
}

/// A row's bars: ground-truth and predicted action per dimension, the legend
/// when `legend`.
fn draw_action_bars(
    area: &DrawingArea<BitMapBackend, Shift>,
    row: &TransitionRow,
    legend: bool,
) -> Result<(), DrawError> {
    let m = row
        .truth
        .iter()
        .chain(&row.predicted)
        .map(|v| v.abs())
        .fold(0.5f32, f32::max) as f64
        * 1.15;
    let mut chart = ChartBuilder::on(area)
        .margin(6)
        .x_label_area_size(18)
        .y_label_area_size(40)
        .build_cartesian_2d(0f64..A as f64, -m..m)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .y_labels(5)
        .x_labels(A * 2 + 1)
        .x_label_formatter(&dim_label)
        .label_style(("sans-serif", 11))
        .draw()?;
    let series = [
        (&row.truth, 0.1, "ground truth", RGBColor(90, 90, 90)),
        (&row.predicted, 0.52, "predicted", RGBColor(220, 90, 30)),
    ];
    for (values, left, label, color) in series {
        chart
            .draw_series(values.iter().enumerate().map(|(d, v)| {
                let x = d as f64 + left;
                Rectangle::new([(x, 0.0), (x + 0.38, *v as f64)], color.filled())
            }))?
            .label(label)
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], color.filled()));
    }
    if legend {
        draw_legend(&mut chart, 11)?;
    }
    Ok(())
}

/// Copies `f`, scaled (nearest) to THUMB x THUMB, into the canvas at (x0, y0).
fn blit(buf: &mut [u8], w: usize, f: &Frame, x0: usize, y0: usize) {
    if f.width == 0 || f.height == 0 || f.rgb.len() != f.width * f.height * 3 {
        return;
    }
    for y in 0..THUMB {
        let sy = y * f.height / THUMB;
        for x in 0..THUMB {
            let sx = x * f.width / THUMB;
            let s = (sy * f.width + sx) * 3;
            let d = ((y0 + y) * w + x0 + x) * 3;
            if d + 3 <= buf.len() {
                buf[d..d + 3].copy_from_slice(&f.rgb[s..s + 3]);
            }
        }
    }
}

/// `sweep.png` panels: validation MSE against demos or k, one line per model
/// and protocol (mean ± sd over seeds).
pub fn sweep(panels_: &[Panel]) -> Result<Vec<u8>, TrainError> {
    panels("sweep.png", panels_)
}

/// One panel of a multi-panel line figure: title, axis labels, lines.
#[derive(Debug, Clone)]
pub struct Panel {
    /// Caption.
    pub title: String,
    /// x and y axis labels.
    pub desc: (String, String),
    /// Lines with ± sd error bars (none drawn where sd is 0).
    pub lines: Vec<SweepLine>,
}

/// A line chart (PNG bytes) of `lines` with ± sd error bars, axes labelled
/// `desc` (x, y); `file` names it in errors.
pub fn line_chart(
    file: &str,
    title: &str,
    desc: (&str, &str),
    lines: &[SweepLine],
) -> Result<Vec<u8>, TrainError> {
    let panel = Panel {
        title: title.into(),
        desc: (desc.0.into(), desc.1.into()),
        lines: lines.to_vec(),
    };
    panels(file, &[panel])
}

/// Panels side by side, 900 x 560 each (PNG bytes); `file` names it in errors.
pub fn panels(file: &str, panels: &[Panel]) -> Result<Vec<u8>, TrainError> {
    let (w, h) = (900 * panels.len().max(1) as u32, 560);
    let buf = canvas(file, w, h, |root| {
        root.fill(&WHITE)?;
        let areas = root.split_evenly((1, panels.len().max(1)));
        for (area, p) in areas.iter().zip(panels) {
            draw_lines(area, p)?;
        }
        Ok(())
    })?;
    png(file, w, h, buf)
}

/// Decimals that tell apart the labels of an axis spanning `span`: plotters puts at
/// most ten ticks on it, at a round step of at least `span / 10`, so that step's
/// first significant decimal is enough (similarities spanning 0.975-1.0 need three).
fn tick_decimals(span: f64) -> usize {
    let step = span / 10.0;
    if !step.is_finite() || step <= 0.0 || step >= 1.0 {
        return 0;
    }
    (-step.log10()).ceil() as usize
}

/// Draws one panel's lines with their error bars and legend into `area`.
fn draw_lines(area: &DrawingArea<BitMapBackend, Shift>, p: &Panel) -> Result<(), DrawError> {
    let lines = &p.lines;
    let xs: Vec<f64> = lines
        .iter()
        .flat_map(|l| l.points.iter().map(|p| p.0))
        .collect();
    let (x0, x1) = (
        xs.iter().copied().fold(f64::INFINITY, f64::min).min(1e9),
        xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    let (x0, x1) = if x1 > x0 {
        (x0, x1)
    } else {
        (x0.min(1e9) - 1.0, x0.min(1e9) + 1.0)
    };
    let pad = (x1 - x0) * 0.05;
    // From 0, or below it for negative values (rewards); headroom for the legend.
    let ymin = lines
        .iter()
        .flat_map(|l| l.points.iter().map(|p| p.1 - p.2))
        .fold(0.0, f64::min);
    let ymax = y_top(
        lines
            .iter()
            .flat_map(|l| l.points.iter().map(|p| p.1 + p.2 - ymin)),
        1.4,
    ) + ymin;
    let mut chart = titled_chart(area, &p.title, (x0 - pad)..(x1 + pad), ymin * 1.1..ymax)?;
    let decimals = tick_decimals(x1 - x0 + 2.0 * pad);
    chart
        .configure_mesh()
        .x_desc(p.desc.0.as_str())
        .x_label_formatter(&|x| format!("{x:.decimals$}"))
        .y_desc(p.desc.1.as_str())
        .label_style(("sans-serif", 14))
        .draw()?;
    let palette = [BLUE, RED, GREEN, MAGENTA, CYAN, BLACK];
    for (i, l) in lines.iter().enumerate() {
        let color = palette[i % palette.len()];
        let style = color.stroke_width(2);
        let pts: Vec<(f64, f64)> = l.points.iter().map(|p| (p.0, p.1)).collect();
        let anno = if l.dashed {
            chart.draw_series(DashedLineSeries::new(pts.clone(), 8, 5, style))?
        } else {
            chart.draw_series(LineSeries::new(pts.clone(), style))?
        };
        anno.label(l.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        chart.draw_series(
            l.points
                .iter()
                .filter(|p| p.2 > 0.0)
                .map(|p| ErrorBar::new_vertical(p.0, p.1 - p.2, p.1, p.1 + p.2, color.filled(), 8)),
        )?;
    }
    draw_legend(&mut chart, 14)
}

/// `retrieval.png`: the top-1 similarity histograms of both splits (fraction
/// of queries per bin) and the validation MSE by similarity decile, the
/// model's beside the kNN prior's.
pub fn retrieval(title: &str, d: &RetrievalDiagnostics) -> Result<Vec<u8>, TrainError> {
    let centres: Vec<f64> = d
        .bin_edges
        .windows(2)
        .map(|w| (w[0] + w[1]) / 2.0)
        .collect();
    let fractions = |label: &str, s: &SimilarityDistribution, dashed: bool| SweepLine {
        label: format!(
            "{label} ({} queries, median {:.3})",
            s.queries, s.quantiles[3]
        ),
        points: centres
            .iter()
            .zip(&s.histogram)
            .map(|(x, c)| (*x, *c as f64 / s.queries.max(1) as f64, 0.0))
            .collect(),
        dashed,
    };
    let by_decile = |label: &str, pick: fn(&SimilarityDecile) -> f64, dashed: bool| SweepLine {
        label: label.into(),
        points: d
            .val_by_decile
            .iter()
            .map(|g| (g.decile as f64, pick(g), 0.0))
            .collect(),
        dashed,
    };
    panels(
        "retrieval.png",
        &[
            Panel {
                title: format!("top-1 similarity: {title}"),
                desc: (
                    "cosine similarity of the top-1 neighbour".into(),
                    "fraction of queries".into(),
                ),
                lines: vec![
                    fractions("train", &d.train_top1, false),
                    fractions("val", &d.val_top1, true),
                ],
            },
            Panel {
                title: "val MSE by decile of top-1 similarity".into(),
                desc: (
                    "decile (1 = least similar)".into(),
                    "val MSE (z-scored actions)".into(),
                ),
                lines: vec![
                    by_decile("model", |g| g.val_mse, false),
                    by_decile("kNN prior (mean of the k actions)", |g| g.knn_mse, true),
                ],
            },
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_labels_differ_at_every_span() {
        for (x0, span) in [
            (0.975, 0.025 * 1.1),
            (0.9, 0.3),
            (0.0, 4.0),
            (0.0, 60.0),
            (0.99, 0.002),
        ] {
            let d = tick_decimals(span);
            // The round steps plotters picks are at least span / 10.
            let step = [1.0, 2.0, 5.0, 10.0]
                .iter()
                .map(|m| m * 10f64.powf((span / 10.0).log10().floor()))
                .find(|s| *s >= span / 10.0)
                .unwrap();
            let labels: Vec<String> = (0..=10)
                .map(|i| x0 + i as f64 * step)
                .map(|x| format!("{x:.d$}"))
                .collect();
            let distinct: std::collections::HashSet<&String> = labels.iter().collect();
            assert_eq!(distinct.len(), labels.len(), "span {span}: {labels:?}");
        }
        assert_eq!(tick_decimals(60.0), 0);
        assert_eq!(tick_decimals(0.0275), 3);
    }

    fn decode(png: &[u8]) -> image::RgbImage {
        image::load_from_memory(png).unwrap().to_rgb8()
    }

    #[test]
    fn figures_are_pngs_with_ink() {
        let curves: Vec<EpochRecord> = (1..=5)
            .map(|i| EpochRecord {
                epoch: i,
                lr: 1e-3,
                train_mse: 1.0 / i as f64,
                val_mse: 1.2 / i as f64,
                val_mse_per_dim: vec![0.1; 7],
            })
            .collect();
        let img = decode(&loss_curves("loss", &curves, 5).unwrap());
        assert_eq!(img.dimensions(), (900, 540));
        assert!(
            img.pixels().any(|p| p.0 == [255, 0, 0]),
            "red val line drawn"
        );
        let img = decode(&per_dim_bars("dims", &[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7]).unwrap());
        assert!(img.pixels().filter(|p| p.0 != [255, 255, 255]).count() > 10_000);
        let frame = Frame {
            width: 2,
            height: 2,
            rgb: vec![10, 20, 30, 10, 20, 30, 10, 20, 30, 10, 20, 30],
        };
        let row = TransitionRow {
            title: "ep 0 t 1".into(),
            frame_t: Some(frame.clone()),
            frame_next: None,
            predicted: [0.5, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            truth: [0.4, -1.2, 0.0, 0.0, 0.0, 0.0, 1.0],
        };
        let img = decode(&transitions("t", &[row.clone(), row]).unwrap());
        assert_eq!(img.dimensions(), (1000, 40 + 2 * ROW_H as u32));
        // The frame was copied in, scaled, at its place.
        assert_eq!(img.get_pixel(20, 40 + 18 + 5).0, [10, 20, 30]);
        let line = SweepLine {
            label: "raid (honest)".into(),
            points: vec![(25.0, 0.5, 0.05), (50.0, 0.4, 0.02)],
            dashed: true,
        };
        let panel = |x: &str| Panel {
            title: "sweep".into(),
            desc: (x.into(), "val MSE".into()),
            lines: vec![line.clone()],
        };
        let img = decode(&sweep(&[panel("demos")]).unwrap());
        assert_eq!(img.dimensions(), (900, 560));
        let img = decode(&sweep(&[panel("demos"), panel("k")]).unwrap());
        assert_eq!(img.dimensions(), (1800, 560));
    }
}
