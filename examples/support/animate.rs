//! Animated GIFs of closed loops (`--animate`): the cart pendulum, the double pendulums
//! and the quadrotor drawn frame by frame with plotters' GIF backend. Shapes only (no
//! text, so no font is needed): the scenario's output says which colour is which.

use super::colour;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::error::Error;
use std::path::Path;

/// Frames per second of every animation.
pub const FRAMES_PER_SECOND: f64 = 20.0;

/// One panel's world coordinates: x to the right, y up (m).
type World<'a> = DrawingArea<BitMapBackend<'a>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Which samples the frames of an animation show.
struct Frames {
    /// One frame every this many samples (one per 1/[`FRAMES_PER_SECOND`] s).
    every: usize,
    /// How many frames.
    count: usize,
    /// How many samples the longest run has.
    samples: usize,
}

impl Frames {
    /// The frames of runs of `lengths` samples, `dt` s apart.
    fn of(lengths: impl Iterator<Item = usize>, dt: f64) -> Self {
        let samples = lengths.max().unwrap_or(0);
        let every = ((1.0 / FRAMES_PER_SECOND) / dt).round().max(1.0) as usize;
        Frames {
            every,
            count: samples.div_ceil(every),
            samples,
        }
    }

    /// The sample frame `frame` shows.
    fn sample(&self, frame: usize) -> usize {
        frame * self.every
    }

    /// How far through the run frame `frame` is (0 to 1).
    fn done(&self, frame: usize) -> f64 {
        self.sample(frame) as f64 / (self.samples - 1).max(1) as f64
    }
}

/// Writes `frames` frames of `size` pixels to the GIF at `path`, each drawn by `draw`
/// on a white canvas and shown for 1/[`FRAMES_PER_SECOND`] s.
fn write_gif<'a>(
    path: &Path,
    size: (u32, u32),
    frames: usize,
    mut draw: impl FnMut(usize, &DrawingArea<BitMapBackend<'a>, Shift>) -> Result<(), Box<dyn Error>>,
) -> Result<(), Box<dyn Error>> {
    let delay_ms = (1000.0 / FRAMES_PER_SECOND).round() as u32;
    let root = BitMapBackend::gif(path, size, delay_ms)?.into_drawing_area();
    for frame in 0..frames {
        root.fill(&WHITE)?;
        draw(frame, &root)?;
        root.present()?;
    }
    Ok(())
}

/// `area` with world coordinates x ∈ `x`, y ∈ `y` (m), y up (a chart without axes,
/// labels or caption, so that nothing needs a font).
fn world<'a>(
    area: &DrawingArea<BitMapBackend<'a>, Shift>,
    x: (f64, f64),
    y: (f64, f64),
) -> Result<World<'a>, Box<dyn Error>> {
    let chart = ChartBuilder::on(area).build_cartesian_2d(x.0..x.1, y.0..y.1)?;
    Ok(chart.plotting_area().clone())
}

/// A bar along the bottom of `area` whose length is the fraction `done` of its width.
fn progress_bar(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    done: f64,
) -> Result<(), Box<dyn Error>> {
    let (w, h) = area.dim_in_pixel();
    let (w, h) = (w as i32, h as i32);
    let end = (done.clamp(0.0, 1.0) * w as f64) as i32;
    area.draw(&Rectangle::new(
        [(0, h - 4), (end, h)],
        BLACK.mix(0.4).filled(),
    ))?;
    Ok(())
}

/// The cart pendulum (θ = 0 upright, pole `length` m) in one lane per run, runs given
/// as (states, colour index), states (θ, ω, x, v) sampled every `dt` s.
pub fn cart_pendulum(
    path: &Path,
    runs: &[(&[needle::nalgebra::Vector4<f64>], usize)],
    length: f64,
    dt: f64,
) -> Result<(), Box<dyn Error>> {
    let frames = Frames::of(runs.iter().map(|(s, _)| s.len()), dt);
    let lane_height = 150;
    let size = (480, lane_height * runs.len() as u32);
    // The same scale on both axes.
    let half_height = 1.25 * length;
    let half_width = half_height * size.0 as f64 / lane_height as f64;
    let (x_range, y_range) = ((-half_width, half_width), (-half_height, half_height));
    write_gif(path, size, frames.count, |frame, root| {
        let k = frames.sample(frame);
        let lanes = root.split_evenly((runs.len(), 1));
        for (lane, (states, c)) in lanes.iter().zip(runs) {
            let x = states[k.min(states.len() - 1)];
            let (theta, cart) = (x[0], x[2]);
            let w = world(lane, x_range, y_range)?;
            let ink = colour(*c);
            w.draw(&PathElement::new(
                vec![(x_range.0, 0.0), (x_range.1, 0.0)],
                BLACK.mix(0.3).stroke_width(2),
            ))?;
            let (cw, ch) = (0.4 * length, 0.18 * length);
            w.draw(&Rectangle::new(
                [(cart - cw / 2.0, -ch / 2.0), (cart + cw / 2.0, ch / 2.0)],
                ink.mix(0.35).filled(),
            ))?;
            let bob = (cart + length * theta.sin(), length * theta.cos());
            w.draw(&PathElement::new(
                vec![(cart, 0.0), bob],
                ink.stroke_width(4),
            ))?;
            w.draw(&Circle::new(bob, 7, ink.filled()))?;
            w.draw(&Circle::new((cart, 0.0), 3, BLACK.filled()))?;
            progress_bar(lane, frames.done(frame))?;
        }
        Ok(())
    })
}

/// A double pendulum (both angles 0 hanging, θ₂ relative to link 1; links `lengths`
/// m) in one panel per run, runs given as (states, colour index), states (θ₁, θ₂, ω₁,
/// ω₂) sampled every `dt` s.
pub fn double_pendulum(
    path: &Path,
    runs: &[(&[needle::nalgebra::Vector4<f64>], usize)],
    lengths: (f64, f64),
    dt: f64,
) -> Result<(), Box<dyn Error>> {
    let frames = Frames::of(runs.iter().map(|(s, _)| s.len()), dt);
    let reach = 1.1 * (lengths.0 + lengths.1);
    let panel = 200;
    let size = (panel * runs.len() as u32, panel);
    write_gif(path, size, frames.count, |frame, root| {
        let k = frames.sample(frame);
        let panels = root.split_evenly((1, runs.len()));
        for (area, (states, c)) in panels.iter().zip(runs) {
            let x = states[k.min(states.len() - 1)];
            let w = world(area, (-reach, reach), (-reach, reach))?;
            let ink = colour(*c);
            let elbow = (lengths.0 * x[0].sin(), -lengths.0 * x[0].cos());
            let tip = (
                elbow.0 + lengths.1 * (x[0] + x[1]).sin(),
                elbow.1 - lengths.1 * (x[0] + x[1]).cos(),
            );
            // Upright, as a faint guide.
            w.draw(&PathElement::new(
                vec![(0.0, 0.0), (0.0, lengths.0 + lengths.1)],
                BLACK.mix(0.12).stroke_width(2),
            ))?;
            w.draw(&PathElement::new(
                vec![(0.0, 0.0), elbow, tip],
                ink.stroke_width(4),
            ))?;
            w.draw(&Circle::new(elbow, 4, BLACK.filled()))?;
            w.draw(&Circle::new(tip, 6, ink.filled()))?;
            w.draw(&Circle::new((0.0, 0.0), 4, BLACK.filled()))?;
            progress_bar(area, frames.done(frame))?;
        }
        Ok(())
    })
}

/// The quadrotor seen from above (x, y) and from the side (x, z), every run in the same
/// two panels with its trail, runs given as (states, colour index) with states (p, φ,
/// θ, ψ, v, ω) sampled every `dt` s; the target at the origin. Arms drawn `arm` m long.
pub fn quadrotor(
    path: &Path,
    runs: &[(&[needle::nalgebra::SVector<f64, 12>], usize)],
    arm: f64,
    dt: f64,
) -> Result<(), Box<dyn Error>> {
    let frames = Frames::of(runs.iter().map(|(s, _)| s.len()), dt);
    let (lo, hi) = (-1.7, 1.7);
    write_gif(path, (640, 320), frames.count, |frame, root| {
        let k = frames.sample(frame);
        let views = root.split_evenly((1, 2));
        // Top view: (x, y); side view: (x, z).
        for (view, area) in views.iter().enumerate() {
            let w = world(area, (lo, hi), (lo, hi))?;
            let project =
                |p: needle::nalgebra::Vector3<f64>| (p[0], if view == 0 { p[1] } else { p[2] });
            w.draw(&Circle::new((0.0, 0.0), 5, BLACK.mix(0.5).stroke_width(2)))?;
            for (states, c) in runs {
                let ink = colour(*c);
                let now = k.min(states.len() - 1);
                let trail: Vec<(f64, f64)> = states[..=now]
                    .iter()
                    .map(|x| project(x.fixed_rows::<3>(0).into_owned()))
                    .collect();
                w.draw(&PathElement::new(trail, ink.mix(0.6).stroke_width(2)))?;
                let x = states[now];
                let rotation = needle::nalgebra::Rotation3::from_euler_angles(x[3], x[4], x[5]);
                let centre = x.fixed_rows::<3>(0).into_owned();
                for axis in [
                    needle::nalgebra::Vector3::x(),
                    needle::nalgebra::Vector3::y(),
                ] {
                    let a = rotation * axis * arm;
                    w.draw(&PathElement::new(
                        vec![project(centre - a), project(centre + a)],
                        ink.stroke_width(3),
                    ))?;
                }
                w.draw(&Circle::new(project(centre), 3, ink.filled()))?;
            }
            progress_bar(area, frames.done(frame))?;
        }
        Ok(())
    })
}
