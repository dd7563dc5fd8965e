//! What every example binary shares: the output folder, CSV files, SVG plots, JSON and
//! progress bars. (A module of each example, not an example itself.)
#![allow(dead_code)]

pub mod animate;
pub mod double_pendulum;
pub mod forward_by_hand;
pub mod front;
pub mod panoc;
pub mod quadrotor_by_hand;
pub mod shard;

use indicatif::{ProgressBar, ProgressStyle};
use plotters::prelude::*;
use std::fs;
use std::io::{self, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// An example's exit: on an error, its message and each of its causes on stderr (as
/// `error: …` lines, rather than Rust's `Debug` dump of the value) and exit code 1.
pub fn exit_with(result: Result<(), Box<dyn std::error::Error>>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error}");
            let mut cause = error.source();
            while let Some(inner) = cause {
                eprintln!("caused by: {inner}");
                cause = inner.source();
            }
            ExitCode::FAILURE
        }
    }
}

/// [`Acceptance`](needle::core::Acceptance) on the command line.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum AcceptanceArg {
    /// Any candidate that lowers J.
    Decrease,
    /// iSAC's contractive test as well.
    Contractive,
}

impl From<AcceptanceArg> for needle::core::Acceptance {
    fn from(arg: AcceptanceArg) -> Self {
        match arg {
            AcceptanceArg::Decrease => Self::Decrease,
            AcceptanceArg::Contractive => Self::Contractive,
        }
    }
}

/// The flags every example takes, whatever the scenario (`#[command(flatten)]`).
#[derive(clap::Args)]
pub struct OutputArgs {
    /// Folder for CSV and SVG files [default: target/needle/<example>/<scenario>/]
    #[arg(long, global = true)]
    pub out: Option<PathBuf>,
    /// Print one JSON object of the headline figures instead of the table
    #[arg(long, global = true)]
    pub json: bool,
}

/// Where a scenario writes, and whether it prints JSON instead of a table.
pub struct Output {
    /// The folder of CSV and SVG files.
    pub dir: PathBuf,
    /// Print one JSON object on stdout instead of the table.
    pub json: bool,
}

impl Output {
    /// `--out DIR`, or `target/needle/<model>/<scenario>/`; created if missing.
    pub fn new(model: &str, scenario: &str, args: &OutputArgs) -> io::Result<Self> {
        let dir = args
            .out
            .clone()
            .unwrap_or_else(|| Path::new("target/needle").join(model).join(scenario));
        fs::create_dir_all(&dir)?;
        Ok(Output {
            dir,
            json: args.json,
        })
    }

    /// Writes `rows` under `header` to `<dir>/<name>.csv`.
    pub fn csv(
        &self,
        name: &str,
        header: &[&str],
        rows: impl IntoIterator<Item = Vec<f64>>,
    ) -> io::Result<()> {
        self.csv_text(
            name,
            header,
            rows.into_iter()
                .map(|row| row.iter().map(|v| v.to_string()).collect()),
        )
    }

    /// Writes rows of text cells (no commas inside) under `header` to `<dir>/<name>.csv`.
    pub fn csv_text(
        &self,
        name: &str,
        header: &[&str],
        rows: impl IntoIterator<Item = Vec<String>>,
    ) -> io::Result<()> {
        let mut file = io::BufWriter::new(fs::File::create(self.dir.join(format!("{name}.csv")))?);
        writeln!(file, "{}", header.join(","))?;
        for cells in rows {
            writeln!(file, "{}", cells.join(","))?;
        }
        file.flush()
    }

    /// The path of `<dir>/<name>.svg`.
    pub fn svg(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.svg"))
    }

    /// The path of GIF `name` in the folder.
    pub fn gif(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.gif"))
    }

    /// Prints the table line unless JSON was asked for.
    pub fn say(&self, line: impl AsRef<str>) {
        if !self.json {
            println!("{}", line.as_ref());
        }
    }

    /// Prints `value` as one JSON object if JSON was asked for.
    pub fn json(&self, value: &serde_json::Value) {
        if self.json {
            println!("{value}");
        }
    }

    /// A progress bar of `len` steps, hidden with `--json` or when stdout is not a terminal.
    pub fn progress(&self, len: u64, what: &str) -> ProgressBar {
        if self.json || !io::stdout().is_terminal() {
            return ProgressBar::hidden();
        }
        let bar = ProgressBar::new(len);
        if let Ok(style) = ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} ({eta})") {
            bar.set_style(style.progress_chars("=> "));
        }
        bar.set_message(what.to_owned());
        bar
    }
}

/// The median of `values` (sorted in place).
pub fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

/// µs of one call of `f`: the median over `batches` batches of `per_batch` calls.
pub fn time_us(batches: usize, per_batch: usize, mut f: impl FnMut()) -> f64 {
    let mut batches: Vec<f64> = (0..batches)
        .map(|_| {
            let start = Instant::now();
            for _ in 0..per_batch {
                f();
            }
            start.elapsed().as_secs_f64() * 1e6 / per_batch as f64
        })
        .collect();
    median(&mut batches)
}

/// One labelled series of (x, y) points.
pub struct Series {
    /// The legend label.
    pub label: String,
    /// The points.
    pub points: Vec<(f64, f64)>,
}

impl Series {
    /// A series from a label and points.
    pub fn new(label: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Series {
            label: label.into(),
            points,
        }
    }
}

/// The colours of successive series.
pub fn colour(i: usize) -> RGBColor {
    const PALETTE: [RGBColor; 6] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
        RGBColor(255, 127, 14),
        RGBColor(23, 190, 207),
    ];
    PALETTE[i % PALETTE.len()]
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 * (1.0 + hi.abs()) {
        return (lo - 0.5, hi + 0.5);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

/// The runs of finite points of a series: a non-finite y breaks the line.
fn segments(points: &[(f64, f64)]) -> Vec<Vec<(f64, f64)>> {
    let mut out = vec![Vec::new()];
    for &p in points {
        if p.0.is_finite() && p.1.is_finite() {
            out.last_mut().expect("one segment").push(p);
        } else if !out.last().expect("one segment").is_empty() {
            out.push(Vec::new());
        }
    }
    out.retain(|s| !s.is_empty());
    out
}

/// Series with more points than this are drawn as lines without markers.
const MARKER_LIMIT: usize = 60;

fn plot_error(e: impl std::fmt::Display) -> io::Error {
    io::Error::other(e.to_string())
}

/// A line plot of `series` to `path`; with `log_y` the y axis is logarithmic (points
/// with y ≤ 0 are left out) and every point is marked, as in convergence plots.
pub fn line_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    log_y: bool,
) -> io::Result<()> {
    let root = SVGBackend::new(path, (800, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let (x0, x1) = range(series.iter().flat_map(|s| s.points.iter().map(|p| p.0)));
    if log_y {
        let ys = series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.1))
            .filter(|y| *y > 0.0 && y.is_finite());
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for y in ys {
            lo = lo.min(y);
            hi = hi.max(y);
        }
        if !lo.is_finite() {
            (lo, hi) = (1e-6, 1.0);
        }
        let (lo, hi) = (lo / 3.0, hi * 3.0);
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, (lo..hi).log_scale())
            .map_err(plot_error)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .draw()
            .map_err(plot_error)?;
        for (i, s) in series.iter().enumerate() {
            let c = colour(i);
            let pts: Vec<(f64, f64)> = s
                .points
                .iter()
                .map(|&(x, y)| (x, if y > 0.0 { y } else { f64::NAN }))
                .collect();
            draw_segments(&mut chart, &pts, c, &s.label)?;
            if s.points.len() <= MARKER_LIMIT {
                chart
                    .draw_series(
                        pts.into_iter()
                            .filter(|p| p.1.is_finite())
                            .map(|p| Circle::new(p, 4, c.filled())),
                    )
                    .map_err(plot_error)?;
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(plot_error)?;
    } else {
        let (y0, y1) = range(series.iter().flat_map(|s| s.points.iter().map(|p| p.1)));
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(plot_error)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .draw()
            .map_err(plot_error)?;
        for (i, s) in series.iter().enumerate() {
            draw_segments(&mut chart, &s.points, colour(i), &s.label)?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(plot_error)?;
    }
    root.present().map_err(plot_error)
}

/// Draws one series as lines broken at non-finite points, labelled once.
fn draw_segments<'a, X, Y>(
    chart: &mut ChartContext<'a, SVGBackend<'a>, Cartesian2d<X, Y>>,
    points: &[(f64, f64)],
    c: RGBColor,
    label: &str,
) -> io::Result<()>
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    for (k, segment) in segments(points).into_iter().enumerate() {
        let drawn = chart
            .draw_series(LineSeries::new(segment, c.stroke_width(2)))
            .map_err(plot_error)?;
        if k == 0 {
            drawn.label(label.to_owned()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
            });
        }
    }
    Ok(())
}

/// A planar path plot with equal axis scales: each series is a path (x, y), and
/// `poses` (series index, x, y, heading) are drawn as arrows (robot snapshots);
/// `obstacle` (centre x, y, radius) is drawn as a grey disc.
pub fn path_plot(
    path: &Path,
    title: &str,
    unit: &str,
    series: &[Series],
    poses: &[(usize, f64, f64, f64)],
    target: Option<(f64, f64)>,
    obstacle: Option<(f64, f64, f64)>,
) -> io::Result<()> {
    let root = SVGBackend::new(path, (800, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let xs = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.0))
        .chain(target.map(|t| t.0));
    let ys = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1))
        .chain(target.map(|t| t.1));
    let (x0, x1) = range(xs);
    let (y0, y1) = range(ys);
    // Equal scales: widen the narrower range.
    let span = (x1 - x0).max(y1 - y0);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(
            cx - span / 2.0..cx + span / 2.0,
            cy - span / 2.0..cy + span / 2.0,
        )
        .map_err(plot_error)?;
    chart
        .configure_mesh()
        .x_desc(format!("x ({unit})"))
        .y_desc(format!("y ({unit})"))
        .draw()
        .map_err(plot_error)?;
    if let Some((ox, oy, radius)) = obstacle {
        let disc: Vec<(f64, f64)> = (0..=72)
            .map(|k| {
                let a = k as f64 * std::f64::consts::TAU / 72.0;
                (ox + radius * a.cos(), oy + radius * a.sin())
            })
            .collect();
        chart
            .draw_series([Polygon::new(disc.clone(), BLACK.mix(0.25).filled())])
            .map_err(plot_error)?
            .label("obstacle")
            .legend(|(x, y)| {
                Rectangle::new([(x, y - 5), (x + 15, y + 5)], BLACK.mix(0.25).filled())
            });
        chart
            .draw_series([PathElement::new(disc, BLACK.stroke_width(1))])
            .map_err(plot_error)?;
    }
    for (i, s) in series.iter().enumerate() {
        let c = colour(i);
        chart
            .draw_series(LineSeries::new(s.points.clone(), c.stroke_width(2)))
            .map_err(plot_error)?
            .label(s.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    let arrow = span * 0.04;
    for &(i, x, y, heading) in poses {
        let c = colour(i);
        let tip = (x + arrow * heading.cos(), y + arrow * heading.sin());
        chart
            .draw_series([
                PathElement::new(vec![(x, y), tip], c.stroke_width(3)),
                PathElement::new(vec![(x, y), (x, y)], c.stroke_width(1)),
            ])
            .map_err(plot_error)?;
        chart
            .draw_series([Circle::new((x, y), 5, c.filled())])
            .map_err(plot_error)?;
    }
    if let Some(t) = target {
        chart
            .draw_series([Cross::new(t, 8, BLACK.stroke_width(2))])
            .map_err(plot_error)?
            .label("target")
            .legend(|(x, y)| Cross::new((x + 10, y), 5, BLACK.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(plot_error)?;
    root.present().map_err(plot_error)
}

/// The grid value at an integer tick, or nothing between ticks.
fn label(values: &[f64], tick: f64) -> String {
    let k = tick.round();
    if (tick - k).abs() > 1e-6 || k < 0.0 {
        return String::new();
    }
    values
        .get(k as usize)
        .map_or(String::new(), |v| format!("{v:.1}"))
}

/// A heat map of `values[row][column]` in [0, 1] (white to dark blue), each cell
/// labelled with its value in percent.
pub fn heat_map(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    x_values: &[f64],
    y_values: &[f64],
    values: &[Vec<f64>],
) -> io::Result<()> {
    let root = SVGBackend::new(path, (700, 620)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let (nx, ny) = (x_values.len(), y_values.len());
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(-0.5..nx as f64 - 0.5, -0.5..ny as f64 - 0.5)
        .map_err(plot_error)?;
    let xs = x_values.to_vec();
    let ys = y_values.to_vec();
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels(nx)
        .y_labels(ny)
        .x_label_formatter(&|v| {
            xs.get(v.floor() as usize)
                .map_or(String::new(), |x| format!("{x:.1}"))
        })
        .y_label_formatter(&|v| {
            ys.get(v.floor() as usize)
                .map_or(String::new(), |y| format!("{y:.1}"))
        })
        .x_desc(x_label)
        .y_desc(y_label)
        .draw()
        .map_err(plot_error)?;
    for (r, row) in values.iter().enumerate() {
        for (c, value) in row.iter().enumerate() {
            let v = value.clamp(0.0, 1.0);
            let shade = RGBColor(
                (255.0 * (1.0 - 0.85 * v)) as u8,
                (255.0 * (1.0 - 0.65 * v)) as u8,
                (255.0 * (1.0 - 0.25 * v)) as u8,
            );
            let (x0, y0) = (c as f64 - 0.5, r as f64 - 0.5);
            chart
                .draw_series([Rectangle::new(
                    [(x0, y0), (x0 + 1.0, y0 + 1.0)],
                    shade.filled(),
                )])
                .map_err(plot_error)?;
            let text_colour = if v > 0.6 { WHITE } else { BLACK };
            chart
                .draw_series([Text::new(
                    format!("{:.0}", 100.0 * value),
                    (x0 + 0.35, y0 + 0.6),
                    ("sans-serif", 15).into_font().color(&text_colour),
                )])
                .map_err(plot_error)?;
        }
    }
    root.present().map_err(plot_error)
}
