//! `reach-controller plot LOG --out FILE.png|.svg`: stick diagrams like the paper's Figs 3–6
//! (the arm every 75 ms, the tip path, targets and waypoints) in a side (x–z) and a top (x–y)
//! view, and the tip error and the joint torques over time.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use plotters::coord::Shift;
use plotters::prelude::*;
use reach_shared::arm::{Geometry, L1};
use reach_shared::glam::DVec3;
use reach_shared::log::{self, LogRow};

/// Flags of `plot`.
#[derive(Debug, clap::Args)]
pub struct PlotArgs {
    /// Trajectory log (CSV, SPEC §7).
    pub log: PathBuf,
    /// Output picture: `.png` or `.svg`.
    #[arg(long)]
    pub out: PathBuf,
    /// Draw the arm every this many milliseconds.
    #[arg(long, default_value_t = 75.0)]
    pub every_ms: f64,
    /// Title above the picture (default: the log's file name).
    #[arg(long)]
    pub title: Option<String>,
}

// The font travels with the binary (DejaVu Sans, Bitstream Vera licence), so plotting needs no
// system font configuration.
static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

type Err = Box<dyn std::error::Error>;

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    rows: &[LogRow],
    every_s: f64,
    title: &str,
) -> Result<(), Err>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 22))?;
    let (top, bottom) = root.split_vertically(root.dim_in_pixel().1 * 3 / 5);
    let views = top.split_evenly((1, 2));
    let plots = bottom.split_evenly((1, 2));

    // Points to draw: arm sticks every `every_s`, the tip path, targets.
    let mut sticks = Vec::new();
    let mut next_t = 0.0;
    for r in rows {
        if r.t + 1e-9 >= next_t {
            let g = Geometry::new(&r.q);
            sticks.push((g.elbow, g.tip));
            next_t += every_s;
        }
    }
    let path: Vec<DVec3> = rows.iter().map(|r| DVec3::from_array(r.tip)).collect();
    let mut targets: Vec<DVec3> = Vec::new();
    for r in rows {
        let t = DVec3::from_array(r.target);
        if targets.last() != Some(&t) {
            targets.push(t);
        }
    }

    for (area, (name, ax)) in views
        .iter()
        .zip([("side view (x–z)", 2usize), ("top view (x–y)", 1)])
    {
        let coord = |p: DVec3| (p.x, if ax == 2 { p.z } else { p.y });
        let (mut lo, mut hi) = ((0.0f64, 0.0f64), (0.0f64, 0.0f64));
        for p in path
            .iter()
            .chain(&targets)
            .copied()
            .chain(sticks.iter().map(|s| s.0))
        {
            let (a, b) = coord(p);
            lo = (lo.0.min(a), lo.1.min(b));
            hi = (hi.0.max(a), hi.1.max(b));
        }
        let pad = 0.05;
        let span = ((hi.0 - lo.0).max(hi.1 - lo.1) + 2.0 * pad).max(L1);
        let cx = 0.5 * (lo.0 + hi.0);
        let cy = 0.5 * (lo.1 + hi.1);
        let mut chart = ChartBuilder::on(area)
            .caption(name, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(45)
            .build_cartesian_2d(
                (cx - span / 2.0)..(cx + span / 2.0),
                (cy - span / 2.0)..(cy + span / 2.0),
            )?;
        chart
            .configure_mesh()
            .x_desc("x [m]")
            .y_desc(if ax == 2 { "z [m]" } else { "y [m]" })
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        let grey = RGBColor(150, 150, 150);
        for (elbow, tip) in &sticks {
            chart.draw_series(LineSeries::new(
                [(0.0, 0.0), coord(*elbow), coord(*tip)],
                grey.stroke_width(1),
            ))?;
        }
        chart.draw_series(LineSeries::new(
            path.iter().map(|p| coord(*p)),
            BLACK.stroke_width(2),
        ))?;
        let last = targets.len().saturating_sub(1);
        for (i, t) in targets.iter().enumerate() {
            let (a, b) = coord(*t);
            // Waypoints as squares, the final target as a circle (as in the paper's figures).
            if i == last {
                chart.draw_series([Circle::new((a, b), 6, BLACK.filled())])?;
            } else {
                chart.draw_series([Rectangle::new(
                    [(a - 0.008, b - 0.008), (a + 0.008, b + 0.008)],
                    BLACK.filled(),
                )])?;
            }
        }
        chart.draw_series([Circle::new((0.0, 0.0), 4, RED.filled())])?;
    }

    let t_end = rows.last().map_or(1.0, |r| r.t).max(1e-3);
    // Tip error over time, log scale in mm.
    let err: Vec<(f64, f64)> = rows
        .iter()
        .map(|r| {
            let e = (DVec3::from_array(r.tip) - DVec3::from_array(r.target)).length() * 1e3;
            (r.t, e.max(1e-3))
        })
        .collect();
    let emax = err.iter().map(|e| e.1).fold(1.0f64, f64::max);
    let mut chart = ChartBuilder::on(&plots[0])
        .caption("tip error |r − r_d|", ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..t_end, (1e-3..emax * 1.5).log_scale())?;
    chart.configure_mesh().x_desc("t [s]").y_desc("mm").draw()?;
    chart.draw_series(LineSeries::new(err, BLUE.stroke_width(2)))?;

    let mut chart = ChartBuilder::on(&plots[1])
        .caption("joint torques", ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0..t_end, -85.0..85.0)?;
    chart.configure_mesh().x_desc("t [s]").y_desc("Nm").draw()?;
    for (j, color) in [RED, GREEN, BLUE].into_iter().enumerate() {
        chart
            .draw_series(LineSeries::new(
                rows.iter().map(|r| (r.t, r.tau[j])),
                color.stroke_width(1),
            ))?
            .label(format!("τ{}", j + 1))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 15, y)], color));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

/// Writes the picture for `rows`.
pub fn plot(rows: &[LogRow], out: &Path, every_ms: f64, title: &str) -> Result<(), Err> {
    register_font();
    let size = (1400, 1000);
    match out.extension().and_then(|e| e.to_str()) {
        Some("svg") => draw(
            SVGBackend::new(out, size).into_drawing_area(),
            rows,
            every_ms / 1e3,
            title,
        ),
        Some("png") => draw(
            BitMapBackend::new(out, size).into_drawing_area(),
            rows,
            every_ms / 1e3,
            title,
        ),
        _ => Err("--out must end in .png or .svg".into()),
    }
}

pub fn main(a: PlotArgs) -> ExitCode {
    let rows = match log::read_file(&a.log) {
        Ok(r) if !r.is_empty() => r,
        Ok(_) => {
            eprintln!("error: {} has no samples", a.log.display());
            return ExitCode::from(2);
        }
        Err(e) => {
            eprintln!("error: {}: {e}", a.log.display());
            return ExitCode::from(2);
        }
    };
    if !(a.every_ms.is_finite() && a.every_ms > 0.0) {
        eprintln!("error: --every-ms must be > 0");
        return ExitCode::from(2);
    }
    let title = a.title.clone().unwrap_or_else(|| {
        a.log
            .file_name()
            .map_or(String::new(), |n| n.to_string_lossy().into())
    });
    match plot(&rows, &a.out, a.every_ms, &title) {
        Ok(()) => {
            eprintln!("wrote {}", a.out.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: plotting {}: {e}", a.out.display());
            ExitCode::from(2)
        }
    }
}
