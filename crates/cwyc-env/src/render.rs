//! Rendering of the arena to RGB frames, PNG images and animated GIFs.
//!
//! A software rasteriser ([`tiny_skia`], anti-aliased) draws the walls, every task's goal as a
//! ring of radius δ in the task's colour, the objects as squares coloured by kind (a dark
//! outline and a line to the agent while held: the possession joint) and the agent as a blue
//! ball. Frames are RGB, row-major, top row first, with `y` pointing up in the arena.
//! Images are encoded with the `image` crate.

use std::path::Path;

use tiny_skia::{Color, FillRule, Paint, PathBuilder, Pixmap, Rect, Stroke, Transform};

use crate::arena::Arena;
use crate::config::ObjectKind;
use crate::error::{ArenaError, Result};

/// An RGB image.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Frame {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `3 × width × height` bytes, row-major, top row first.
    pub rgb: Vec<u8>,
}

const BACKGROUND: [u8; 3] = [244, 241, 234];
const WALL: [u8; 3] = [70, 70, 70];
const AGENT: [u8; 3] = [40, 90, 200];

/// The colour of task `i` (locomotion first, then one per object) and of its object.
pub fn task_color(arena: &Arena, task: usize) -> [u8; 3] {
    if task == 0 {
        return AGENT;
    }
    match arena.config().objects[task - 1].kind {
        ObjectKind::Static => [30, 30, 30],
        ObjectKind::Tool => [235, 140, 20],
        ObjectKind::Heavy => [130, 75, 35],
        ObjectKind::Unreliable => [140, 60, 170],
        ObjectKind::Random => [120, 140, 150],
    }
}

fn paint(c: [u8; 3]) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color_rgba8(c[0], c[1], c[2], 255);
    p.anti_alias = true;
    p
}

/// Smallest frame side in pixels.
pub const MIN_FRAME_SIZE: u32 = 16;
/// Largest frame side in pixels (a 4096² frame is 48 MiB of RGB).
pub const MAX_FRAME_SIZE: u32 = 4096;

/// Checks a frame side against [`MIN_FRAME_SIZE`]`..=`[`MAX_FRAME_SIZE`].
///
/// # Errors
/// [`ArenaError::Render`] stating the allowed range.
pub fn check_frame_size(size: u32) -> Result<()> {
    if (MIN_FRAME_SIZE..=MAX_FRAME_SIZE).contains(&size) {
        Ok(())
    } else {
        Err(ArenaError::Render(format!(
            "frame size {size} px: must be in {MIN_FRAME_SIZE}..={MAX_FRAME_SIZE}"
        )))
    }
}

/// Renders the arena's current state as a square `size × size` RGB frame. `highlight` draws
/// that task's goal with a thicker ring.
///
/// # Errors
/// [`ArenaError::Render`] if `size` is outside [`check_frame_size`]'s range.
pub fn render(arena: &Arena, size: u32, highlight: Option<usize>) -> Result<Frame> {
    check_frame_size(size)?;
    let cfg = arena.config();
    let mut pm = Pixmap::new(size, size)
        .ok_or_else(|| ArenaError::Render(format!("cannot allocate a {size}×{size} frame")))?;
    pm.fill(Color::from_rgba8(
        BACKGROUND[0],
        BACKGROUND[1],
        BACKGROUND[2],
        255,
    ));
    let extent = cfg.half_size + cfg.wall_thickness;
    let scale = size as f32 / (2.0 * extent);
    let tx = |x: f32| (x + extent) * scale;
    let ty = |y: f32| (extent - y) * scale;
    let id = Transform::identity();

    // Walls: four bands around the interior.
    let (inner, full) = (cfg.wall_thickness * scale, size as f32);
    for r in [
        Rect::from_xywh(0.0, 0.0, full, inner),
        Rect::from_xywh(0.0, full - inner, full, inner),
        Rect::from_xywh(0.0, 0.0, inner, full),
        Rect::from_xywh(full - inner, 0.0, inner, full),
    ]
    .into_iter()
    .flatten()
    {
        pm.fill_rect(r, &paint(WALL), id, None);
    }

    // Goals.
    for task in 0..arena.tasks().len() {
        let g = arena.goal(task);
        if let Some(path) =
            PathBuilder::from_circle(tx(g[0]), ty(g[1]), arena.tasks()[task].delta * scale)
        {
            let width = if highlight == Some(task) { 3.0 } else { 1.2 };
            pm.stroke_path(
                &path,
                &paint(task_color(arena, task)),
                &Stroke {
                    width,
                    ..Stroke::default()
                },
                id,
                None,
            );
        }
    }

    // Objects, then the agent on top.
    let agent = arena.agent_position();
    for (i, o) in cfg.objects.iter().enumerate() {
        let [x, y] = arena.object_position(i);
        let h = o.half_size;
        if let Some(r) = Rect::from_xywh(tx(x - h), ty(y + h), 2.0 * h * scale, 2.0 * h * scale) {
            pm.fill_rect(r, &paint(task_color(arena, i + 1)), id, None);
            if arena.is_held(i) {
                let outline = PathBuilder::from_rect(r);
                pm.stroke_path(
                    &outline,
                    &paint([20, 20, 20]),
                    &Stroke {
                        width: 2.0,
                        ..Stroke::default()
                    },
                    id,
                    None,
                );
                let mut pb = PathBuilder::new();
                pb.move_to(tx(agent[0]), ty(agent[1]));
                pb.line_to(tx(x), ty(y));
                if let Some(line) = pb.finish() {
                    pm.stroke_path(
                        &line,
                        &paint([20, 20, 20]),
                        &Stroke {
                            width: 1.5,
                            ..Stroke::default()
                        },
                        id,
                        None,
                    );
                }
            }
        }
    }
    if let Some(ball) =
        PathBuilder::from_circle(tx(agent[0]), ty(agent[1]), cfg.agent.radius * scale)
    {
        pm.fill_path(&ball, &paint(AGENT), FillRule::Winding, id, None);
    }

    // tiny-skia stores premultiplied RGBA; everything drawn is opaque, so dropping alpha is exact.
    let rgb = pm
        .data()
        .chunks_exact(4)
        .flat_map(|p| [p[0], p[1], p[2]])
        .collect();
    Ok(Frame {
        width: size,
        height: size,
        rgb,
    })
}

/// Writes a frame as PNG.
///
/// # Errors
/// [`ArenaError::Render`] if the file cannot be written.
pub fn save_png(frame: &Frame, path: &Path) -> Result<()> {
    image::save_buffer_with_format(
        path,
        &frame.rgb,
        frame.width,
        frame.height,
        image::ExtendedColorType::Rgb8,
        image::ImageFormat::Png,
    )
    .map_err(|e| ArenaError::Render(format!("{}: {e}", path.display())))
}

/// Writes frames as an animated GIF that loops forever, `delay_ms` per frame.
///
/// # Errors
/// [`ArenaError::Render`] if there are no frames, frames differ in size, or writing fails.
pub fn save_gif(frames: &[Frame], delay_ms: u32, path: &Path) -> Result<()> {
    let first = frames
        .first()
        .ok_or_else(|| ArenaError::Render("an animation needs at least one frame".into()))?;
    if frames
        .iter()
        .any(|f| f.width != first.width || f.height != first.height)
    {
        return Err(ArenaError::Render(
            "all frames of an animation must have the same size".into(),
        ));
    }
    let err = |e: image::ImageError| ArenaError::Render(format!("{}: {e}", path.display()));
    let file = std::fs::File::create(path)
        .map_err(|e| ArenaError::Render(format!("{}: {e}", path.display())))?;
    let mut enc = image::codecs::gif::GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
    enc.set_repeat(image::codecs::gif::Repeat::Infinite)
        .map_err(err)?;
    for f in frames {
        let rgba: Vec<u8> = f
            .rgb
            .chunks_exact(3)
            .flat_map(|p| [p[0], p[1], p[2], 255])
            .collect();
        let img = image::RgbaImage::from_raw(f.width, f.height, rgba)
            .expect("invariant: buffer matches frame size");
        let delay = image::Delay::from_numer_denom_ms(delay_ms, 1);
        enc.encode_frame(image::Frame::from_parts(img, 0, 0, delay))
            .map_err(err)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pixel(f: &Frame, x: f32, y: f32, arena: &Arena) -> [u8; 3] {
        let cfg = arena.config();
        let extent = cfg.half_size + cfg.wall_thickness;
        let scale = f.width as f32 / (2.0 * extent);
        let (px, py) = (
            ((x + extent) * scale) as usize,
            ((extent - y) * scale) as usize,
        );
        let i = 3 * (py * f.width as usize + px);
        [f.rgb[i], f.rgb[i + 1], f.rgb[i + 2]]
    }

    #[test]
    fn frame_shows_agent_objects_and_walls_where_they_are() {
        let mut arena = Arena::from_preset("tool-use").unwrap();
        arena.reset(3).unwrap();
        let f = render(&arena, 200, Some(1)).unwrap();
        assert_eq!(f.rgb.len(), 3 * 200 * 200);
        let [ax, ay] = arena.agent_position();
        assert_eq!(pixel(&f, ax, ay, &arena), AGENT);
        let [tx, ty] = arena.object_position(0);
        assert_eq!(pixel(&f, tx, ty, &arena), task_color(&arena, 1));
        assert_eq!(pixel(&f, -10.2, 0.0, &arena), WALL);
        assert_eq!(pixel(&f, 0.0, 10.2, &arena), WALL);
        let dir = tempfile_dir();
        save_png(&f, &dir.join("a.png")).unwrap();
        save_gif(&[f.clone(), f], 50, &dir.join("a.gif")).unwrap();
        assert!(std::fs::metadata(dir.join("a.gif")).unwrap().len() > 100);
        assert!(save_gif(&[], 50, &dir.join("b.gif")).is_err());
        let _ = std::fs::remove_dir_all(dir);
    }

    fn tempfile_dir() -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("cwyc-render-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }
}
