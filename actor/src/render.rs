//! `cemd-actor render`: a side view of one episode, so a person can see whether a gait walks.
//!
//! The scene's [`Primitive`]s are projected orthographically onto the x-z plane (looking along
//! +y, x to the right, z up), with the camera following the robot's mean x and the ground line
//! fixed near the bottom. Ground ticks every 0.5 m make forward motion visible. Frames are drawn
//! straight into palette indices (no anti-aliasing), which GIF stores as they are.
//!
//! Outputs: a PNG film strip of a few evenly spaced frames, and an animated GIF of the episode.

use crate::env::{Env, EnvError, Primitive};
use cemd_proto::policy::{PolicyError, PolicyNet};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// How a film is recorded and drawn.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderConfig {
    /// Frame size in pixels.
    pub width: u16,
    pub height: u16,
    /// Scale of the drawing (fixed, so sizes compare between frames and robots).
    pub pixels_per_metre: f32,
    /// Record a frame every this many control steps (2 at dt 0.0165 s: a 30 fps film).
    pub frame_every: usize,
    /// Frames in the PNG film strip.
    pub strip_frames: usize,
    /// Stop after this many steps even if the episode goes on (`None`: the horizon).
    pub max_steps: Option<usize>,
    /// Seeds the reset and, without a policy, the random actions.
    pub seed: u64,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            width: 320,
            height: 240,
            pixels_per_metre: 100.0,
            frame_every: 2,
            strip_frames: 8,
            max_steps: None,
            seed: 0,
        }
    }
}

#[derive(Debug, Error)]
pub enum RenderError {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Policy(#[from] PolicyError),
    #[error("cannot write {path}: {reason}")]
    Write { path: PathBuf, reason: String },
    #[error("the episode produced no frame")]
    NoFrames,
}

/// The palette: background, ground, ticks, time bar, then one colour per part (cycled).
const PALETTE: [[u8; 3]; 12] = [
    [246, 246, 240],
    [60, 60, 60],
    [170, 170, 165],
    [200, 70, 60],
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [23, 190, 207],
    [188, 189, 34],
];
const BACKGROUND: u8 = 0;
const GROUND: u8 = 1;
const TICK: u8 = 2;
const TIME_BAR: u8 = 3;
const FIRST_PART_COLOUR: u8 = 4;

/// One recorded episode: palette-indexed frames and what happened.
#[derive(Debug, Clone)]
pub struct Film {
    pub width: u16,
    pub height: u16,
    pub frames: Vec<Vec<u8>>,
    /// Simulated seconds between frames.
    pub frame_seconds: f32,
    pub steps: usize,
    pub episode_return: f32,
    pub progress: f32,
}

/// Runs one episode (with the policy's deterministic actions, or uniform random ones) and draws
/// every `frame_every`-th step.
pub fn record(
    env: &mut dyn Env,
    policy: Option<&PolicyNet>,
    config: &RenderConfig,
) -> Result<Film, RenderError> {
    let spec = env.spec().clone();
    if let Some(policy) = policy {
        policy.check_fits(spec.obs_dim, spec.act_dim)?;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let max_steps = config.max_steps.unwrap_or(spec.horizon).min(spec.horizon);
    let frame_every = config.frame_every.max(1);
    let mut observation = env.reset(config.seed);
    let mut action = vec![0.0f32; spec.act_dim];
    let mut frames = vec![draw(&env.primitives(), config, 0.0)];
    let mut episode_return = 0.0;
    let mut steps = 0;
    while steps < max_steps {
        match policy {
            Some(policy) => policy.act(&observation, &mut action)?,
            None => {
                for (a, (lo, hi)) in action.iter_mut().zip(spec.action_low.iter().zip(&spec.action_high)) {
                    *a = rng.random_range(*lo..=*hi);
                }
            }
        }
        let result = env.step(&action)?;
        steps += 1;
        episode_return += result.reward;
        observation = result.observation;
        let done = result.terminated || result.truncated;
        if steps % frame_every == 0 || done {
            frames.push(draw(&env.primitives(), config, steps as f32 / max_steps as f32));
        }
        if done {
            break;
        }
    }
    Ok(Film {
        width: config.width,
        height: config.height,
        frames,
        frame_seconds: spec.control_dt * frame_every as f32,
        steps,
        episode_return,
        progress: env.progress(),
    })
}

/// Draws one frame; `time` in [0, 1] fills the bar along the top edge.
pub fn draw(shapes: &[Primitive], config: &RenderConfig, time: f32) -> Vec<u8> {
    let mut canvas = Canvas::new(config.width as usize, config.height as usize);
    let scale = config.pixels_per_metre;
    let camera_x = mean_x(shapes);
    let ground_row = canvas.height as f32 - 24.0;
    let centre_column = canvas.width as f32 * 0.5;
    let to_pixel =
        |x: f32, z: f32| -> (f32, f32) { ((x - camera_x) * scale + centre_column, ground_row - z * scale) };

    // Ground: a line, then ticks every 0.5 m fixed to the world so motion shows.
    canvas.fill_rect(0.0, ground_row, canvas.width as f32, ground_row + 2.0, GROUND);
    let half_view = canvas.width as f32 * 0.5 / scale;
    let first_tick = ((camera_x - half_view) / 0.5).floor() as i64;
    let last_tick = ((camera_x + half_view) / 0.5).ceil() as i64;
    for tick in first_tick..=last_tick {
        let (px, _) = to_pixel(tick as f32 * 0.5, 0.0);
        let length = if tick % 2 == 0 { 10.0 } else { 5.0 };
        canvas.fill_rect(px - 1.0, ground_row + 2.0, px + 1.0, ground_row + 2.0 + length, TICK);
    }

    // Far parts first (larger y is farther from a camera looking along +y).
    let mut order: Vec<usize> = (0..shapes.len()).collect();
    order.sort_by(|&a, &b| depth(&shapes[b]).total_cmp(&depth(&shapes[a])));
    for index in order {
        let colour = FIRST_PART_COLOUR + (index % (PALETTE.len() - FIRST_PART_COLOUR as usize)) as u8;
        match shapes[index] {
            Primitive::Capsule { a, b, radius } => {
                let (a, b) = (to_pixel(a[0], a[2]), to_pixel(b[0], b[2]));
                canvas.fill_capsule(a, b, radius * scale, colour);
            }
            Primitive::Sphere { center, radius } => {
                let c = to_pixel(center[0], center[2]);
                canvas.fill_capsule(c, c, radius * scale, colour);
            }
            Primitive::Cuboid { center, half_extents, rotation } => {
                let corners = box_corners(center, half_extents, rotation).map(|p| to_pixel(p[0], p[2]));
                canvas.fill_convex(&convex_hull(&corners), colour);
            }
        }
    }
    canvas.fill_rect(0.0, 0.0, canvas.width as f32 * time.clamp(0.0, 1.0), 3.0, TIME_BAR);
    canvas.pixels
}

fn mean_x(shapes: &[Primitive]) -> f32 {
    if shapes.is_empty() {
        return 0.0;
    }
    let sum: f32 = shapes
        .iter()
        .map(|s| match *s {
            Primitive::Capsule { a, b, .. } => 0.5 * (a[0] + b[0]),
            Primitive::Sphere { center, .. } | Primitive::Cuboid { center, .. } => center[0],
        })
        .sum();
    sum / shapes.len() as f32
}

fn depth(shape: &Primitive) -> f32 {
    match *shape {
        Primitive::Capsule { a, b, .. } => 0.5 * (a[1] + b[1]),
        Primitive::Sphere { center, .. } | Primitive::Cuboid { center, .. } => center[1],
    }
}

fn box_corners(center: [f32; 3], half: [f32; 3], rotation: [f32; 4]) -> [[f32; 3]; 8] {
    let q = rapier3d::prelude::Rotation::from_array(rotation);
    let c = rapier3d::prelude::Vector::from_array(center);
    std::array::from_fn(|i| {
        let sign = |bit: usize| if i & (1 << bit) == 0 { -1.0 } else { 1.0 };
        let local = rapier3d::prelude::Vector::new(sign(0) * half[0], sign(1) * half[1], sign(2) * half[2]);
        (c + q * local).to_array()
    })
}

/// Counter-clockwise convex hull (Andrew's monotone chain) of a few points.
fn convex_hull(points: &[(f32, f32)]) -> Vec<(f32, f32)> {
    let mut sorted = points.to_vec();
    sorted.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let cross =
        |o: (f32, f32), a: (f32, f32), b: (f32, f32)| (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0);
    let mut hull: Vec<(f32, f32)> = Vec::with_capacity(2 * sorted.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &(f32, f32)>> =
            if pass == 0 { Box::new(sorted.iter()) } else { Box::new(sorted.iter().rev()) };
        for &p in iter {
            while hull.len() >= start + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

struct Canvas {
    width: usize,
    height: usize,
    pixels: Vec<u8>,
}

impl Canvas {
    fn new(width: usize, height: usize) -> Self {
        Self { width, height, pixels: vec![BACKGROUND; width * height] }
    }

    /// Pixel rows/columns whose centres fall in `[lo, hi)`, clamped to the canvas.
    fn span(lo: f32, hi: f32, size: usize) -> std::ops::Range<usize> {
        let lo = lo.floor().clamp(0.0, size as f32) as usize;
        let hi = hi.ceil().clamp(0.0, size as f32) as usize;
        lo..hi.max(lo)
    }

    fn fill_rect(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, colour: u8) {
        for row in Self::span(y0, y1, self.height) {
            for col in Self::span(x0, x1, self.width) {
                self.pixels[row * self.width + col] = colour;
            }
        }
    }

    /// Every pixel within `radius` of the segment a-b (a disc when a == b).
    fn fill_capsule(&mut self, a: (f32, f32), b: (f32, f32), radius: f32, colour: u8) {
        let radius = radius.max(1.0);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let length2 = dx * dx + dy * dy;
        let rows = Self::span(a.1.min(b.1) - radius, a.1.max(b.1) + radius, self.height);
        for row in rows {
            for col in Self::span(a.0.min(b.0) - radius, a.0.max(b.0) + radius, self.width) {
                let (px, py) = (col as f32 + 0.5, row as f32 + 0.5);
                let t = if length2 > 0.0 {
                    (((px - a.0) * dx + (py - a.1) * dy) / length2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let (ex, ey) = (px - (a.0 + t * dx), py - (a.1 + t * dy));
                if ex * ex + ey * ey <= radius * radius {
                    self.pixels[row * self.width + col] = colour;
                }
            }
        }
    }

    /// Every pixel inside a convex polygon given in either winding.
    fn fill_convex(&mut self, polygon: &[(f32, f32)], colour: u8) {
        if polygon.len() < 3 {
            if let (Some(&a), Some(&b)) = (polygon.first(), polygon.last()) {
                self.fill_capsule(a, b, 1.0, colour);
            }
            return;
        }
        let (min_x, max_x) =
            polygon.iter().fold((f32::MAX, f32::MIN), |(lo, hi), p| (lo.min(p.0), hi.max(p.0)));
        let (min_y, max_y) =
            polygon.iter().fold((f32::MAX, f32::MIN), |(lo, hi), p| (lo.min(p.1), hi.max(p.1)));
        for row in Self::span(min_y, max_y + 1.0, self.height) {
            for col in Self::span(min_x, max_x + 1.0, self.width) {
                let p = (col as f32 + 0.5, row as f32 + 0.5);
                let mut sides = polygon
                    .iter()
                    .zip(polygon.iter().cycle().skip(1))
                    .map(|(a, b)| (b.0 - a.0) * (p.1 - a.1) - (b.1 - a.1) * (p.0 - a.0));
                let inside = sides.clone().all(|s| s >= -0.5) || sides.all(|s| s <= 0.5);
                if inside {
                    self.pixels[row * self.width + col] = colour;
                }
            }
        }
    }
}

fn write_error(path: &Path, reason: impl std::fmt::Display) -> RenderError {
    RenderError::Write { path: path.to_path_buf(), reason: reason.to_string() }
}

/// Writes `count` evenly spaced frames side by side (up to four per row) as an RGB PNG.
pub fn write_png_strip(film: &Film, count: usize, path: &Path) -> Result<(), RenderError> {
    if film.frames.is_empty() {
        return Err(RenderError::NoFrames);
    }
    let count = count.clamp(1, film.frames.len());
    let picks: Vec<usize> =
        (0..count).map(|i| if count == 1 { 0 } else { i * (film.frames.len() - 1) / (count - 1) }).collect();
    let (w, h, gap) = (film.width as usize, film.height as usize, 4);
    let columns = count.min(4);
    let rows = count.div_ceil(columns);
    let strip_w = columns * w + (columns - 1) * gap;
    let strip_h = rows * h + (rows - 1) * gap;
    let mut rgb = vec![255u8; strip_w * strip_h * 3];
    for (slot, &frame) in picks.iter().enumerate() {
        let (x0, y0) = ((slot % columns) * (w + gap), (slot / columns) * (h + gap));
        for row in 0..h {
            for col in 0..w {
                let colour = PALETTE[film.frames[frame][row * w + col] as usize];
                let at = ((y0 + row) * strip_w + x0 + col) * 3;
                rgb[at..at + 3].copy_from_slice(&colour);
            }
        }
    }
    let file = File::create(path).map_err(|e| write_error(path, e))?;
    let mut encoder = png::Encoder::new(BufWriter::new(file), strip_w as u32, strip_h as u32);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(|e| write_error(path, e))?;
    writer.write_image_data(&rgb).map_err(|e| write_error(path, e))?;
    writer.finish().map_err(|e| write_error(path, e))
}

/// Writes every frame as a looping animated GIF at the film's real speed.
pub fn write_gif(film: &Film, path: &Path) -> Result<(), RenderError> {
    if film.frames.is_empty() {
        return Err(RenderError::NoFrames);
    }
    let palette: Vec<u8> = PALETTE.iter().flatten().copied().collect();
    let file = File::create(path).map_err(|e| write_error(path, e))?;
    let mut encoder = gif::Encoder::new(BufWriter::new(file), film.width, film.height, &palette)
        .map_err(|e| write_error(path, e))?;
    encoder.set_repeat(gif::Repeat::Infinite).map_err(|e| write_error(path, e))?;
    let delay = (film.frame_seconds * 100.0).round().max(2.0) as u16;
    for pixels in &film.frames {
        let mut frame = gif::Frame::from_indexed_pixels(film.width, film.height, pixels.as_slice(), None);
        frame.delay = delay;
        encoder.write_frame(&frame).map_err(|e| write_error(path, e))?;
    }
    Ok(())
}

/// The GIF's path beside the PNG: `walk.png` gives `walk.gif`.
pub fn gif_path(png_path: &Path) -> PathBuf {
    png_path.with_extension("gif")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_capsule_is_drawn_where_it_is_and_the_ground_is_a_line() {
        let config = RenderConfig::default();
        let shapes = [Primitive::Capsule { a: [0.0, 0.0, 0.5], b: [0.0, 0.0, 1.0], radius: 0.05 }];
        let frame = draw(&shapes, &config, 0.0);
        let w = config.width as usize;
        let ground_row = config.height as usize - 24;
        assert_eq!(frame[ground_row * w + 5], GROUND);
        // Centre column, z = 0.75 m is 75 px above the ground.
        assert_eq!(frame[(ground_row - 75) * w + w / 2], FIRST_PART_COLOUR);
        // 0.2 m to the side is background.
        assert_eq!(frame[(ground_row - 75) * w + w / 2 + 20], BACKGROUND);
    }

    #[test]
    fn a_rotated_box_covers_its_centre_but_not_its_unrotated_corner() {
        let config = RenderConfig::default();
        // 45 degrees about y: a diamond in the side view.
        let shapes = [Primitive::Cuboid {
            center: [0.0, 0.0, 1.0],
            half_extents: [0.3, 0.1, 0.3],
            rotation: [0.0, (std::f32::consts::FRAC_PI_8).sin(), 0.0, (std::f32::consts::FRAC_PI_8).cos()],
        }];
        let frame = draw(&shapes, &config, 0.0);
        let w = config.width as usize;
        let centre_row = config.height as usize - 24 - 100;
        assert_eq!(frame[centre_row * w + w / 2], FIRST_PART_COLOUR);
        let corner = (0.28 * config.pixels_per_metre) as usize;
        assert_eq!(frame[(centre_row - corner) * w + w / 2 + corner], BACKGROUND);
    }

    #[test]
    fn the_hull_of_a_square_and_its_centre_is_the_square() {
        let hull = convex_hull(&[(0.0, 0.0), (1.0, 0.0), (0.5, 0.5), (1.0, 1.0), (0.0, 1.0)]);
        assert_eq!(hull.len(), 4);
    }
}
