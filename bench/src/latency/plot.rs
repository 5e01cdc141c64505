//! The percentile plot: one line per transport, x = percentile on the 1/(1−p) log scale,
//! y = latency in µs (log).

use std::path::Path;

use plotters::prelude::*;

static FONT: &[u8] = include_bytes!("../../../assets/DejaVuSans.ttf");

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// One panel per (title, lines); each line is (label, points (1/(1−p), µs)).
pub type Panel = (String, Vec<(String, Vec<(f64, f64)>)>);

pub fn plot(out: &Path, title: &str, panels: &[Panel]) -> Result<(), Box<dyn std::error::Error>> {
    register_font();
    let h = 560 * panels.len() as u32 + 40;
    let root = BitMapBackend::new(out, (1200, h)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 20))?;
    let areas = root.split_evenly((panels.len(), 1));
    let colors = [
        RGBColor(0x1f, 0x77, 0xb4),
        RGBColor(0xff, 0x7f, 0x0e),
        RGBColor(0x2c, 0xa0, 0x2c),
        RGBColor(0xd6, 0x27, 0x28),
        RGBColor(0x94, 0x67, 0xbd),
        RGBColor(0x8c, 0x56, 0x4b),
    ];
    for ((caption, lines), area) in panels.iter().zip(areas.iter()) {
        let xmax = lines
            .iter()
            .flat_map(|l| l.1.iter().map(|p| p.0))
            .fold(10.0f64, f64::max)
            * 1.5;
        let (ymin, ymax) = lines
            .iter()
            .flat_map(|l| l.1.iter().map(|p| p.1))
            .fold((f64::MAX, 1.0f64), |(a, b), v| (a.min(v), b.max(v)));
        let ymin = (ymin.min(ymax) * 0.7).max(0.01);
        let mut chart = ChartBuilder::on(area)
            .caption(caption, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d((1.0..xmax).log_scale(), (ymin..ymax * 2.0).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("percentile")
            .y_desc("µs")
            .x_label_formatter(&|x| {
                let p = 100.0 * (1.0 - 1.0 / x);
                if p < 99.0 {
                    format!("{p:.0}%")
                } else {
                    let s = format!("{p:.5}");
                    format!("{}%", s.trim_end_matches('0').trim_end_matches('.'))
                }
            })
            .draw()?;
        for (i, (label, pts)) in lines.iter().enumerate() {
            let c = colors[i % colors.len()];
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))?
                .label(label.as_str())
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], c.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
    }
    root.present()?;
    Ok(())
}
