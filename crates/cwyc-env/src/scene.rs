//! The arena as a `foxglove.SceneUpdate` message, so Foxglove's 3D panel can replay rollouts.
//!
//! The types mirror the fields of Foxglove's JSON schema for `foxglove.SceneUpdate` (entities
//! with cube, sphere, cylinder and line primitives; poses, sizes, colours; timestamps as
//! `{sec, nsec}`). Logged on a channel whose schema is named `foxglove.SceneUpdate` with schema
//! encoding `jsonschema` and message encoding `json` (see `cwyc_core::record`), Foxglove draws
//! them. The arena lies in the `z = 0` plane of the frame `arena`.

use schemars::JsonSchema;
use serde::Serialize;

use crate::arena::Arena;
use crate::render::task_color;

/// `foxglove.Time`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, JsonSchema)]
pub struct Time {
    /// Seconds.
    pub sec: u32,
    /// Nanoseconds.
    pub nsec: u32,
}

impl Time {
    /// From nanoseconds.
    pub fn from_nanos(ns: u64) -> Self {
        Self {
            sec: (ns / 1_000_000_000) as u32,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

/// `foxglove.Vector3`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, JsonSchema)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `foxglove.Quaternion`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, JsonSchema)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

/// `foxglove.Pose`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, JsonSchema)]
pub struct Pose {
    /// Position.
    pub position: Vector3,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `foxglove.Color`, components in [0, 1].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, JsonSchema)]
pub struct Color {
    /// Red.
    pub r: f64,
    /// Green.
    pub g: f64,
    /// Blue.
    pub b: f64,
    /// Alpha.
    pub a: f64,
}

/// `foxglove.CubePrimitive`.
#[derive(Clone, Debug, PartialEq, Serialize, JsonSchema)]
pub struct CubePrimitive {
    /// Centre and orientation.
    pub pose: Pose,
    /// Size along each axis.
    pub size: Vector3,
    /// Colour.
    pub color: Color,
}

/// `foxglove.SpherePrimitive`.
#[derive(Clone, Debug, PartialEq, Serialize, JsonSchema)]
pub struct SpherePrimitive {
    /// Centre and orientation.
    pub pose: Pose,
    /// Diameter along each axis.
    pub size: Vector3,
    /// Colour.
    pub color: Color,
}

/// `foxglove.CylinderPrimitive`.
#[derive(Clone, Debug, PartialEq, Serialize, JsonSchema)]
pub struct CylinderPrimitive {
    /// Centre and orientation.
    pub pose: Pose,
    /// Diameter in x and y, height in z.
    pub size: Vector3,
    /// Radius scale at the bottom.
    pub bottom_scale: f64,
    /// Radius scale at the top.
    pub top_scale: f64,
    /// Colour.
    pub color: Color,
}

/// `foxglove.LinePrimitive` (type 2: line list).
#[derive(Clone, Debug, PartialEq, Serialize, JsonSchema)]
pub struct LinePrimitive {
    /// 0 line strip, 1 line loop, 2 line list.
    #[serde(rename = "type")]
    pub kind: u8,
    /// Origin of the points.
    pub pose: Pose,
    /// Line thickness.
    pub thickness: f64,
    /// Whether `thickness` is in pixels.
    pub scale_invariant: bool,
    /// The points.
    pub points: Vec<Vector3>,
    /// Colour.
    pub color: Color,
    /// Per-point colours (empty: use `color`).
    pub colors: Vec<Color>,
    /// Indices into `points` (empty: in order).
    pub indices: Vec<u32>,
}

/// `foxglove.SceneEntity`.
#[derive(Clone, Debug, PartialEq, Serialize, JsonSchema)]
pub struct SceneEntity {
    /// Timestamp.
    pub timestamp: Time,
    /// Frame of reference.
    pub frame_id: String,
    /// Identifier; replaces any earlier entity with the same id.
    pub id: String,
    /// Lifetime (zero: until replaced).
    pub lifetime: Time,
    /// Whether the entity follows its frame.
    pub frame_locked: bool,
    /// Cubes.
    pub cubes: Vec<CubePrimitive>,
    /// Spheres.
    pub spheres: Vec<SpherePrimitive>,
    /// Cylinders.
    pub cylinders: Vec<CylinderPrimitive>,
    /// Lines.
    pub lines: Vec<LinePrimitive>,
}

/// `foxglove.SceneUpdate`.
#[derive(Clone, Debug, PartialEq, Serialize, JsonSchema)]
pub struct SceneUpdate {
    /// Entities to delete (none here: every update replaces entities by id).
    pub deletions: Vec<serde_json::Value>,
    /// Entities to add or replace.
    pub entities: Vec<SceneEntity>,
}

fn rgb(c: [u8; 3], a: f64) -> Color {
    Color {
        r: c[0] as f64 / 255.0,
        g: c[1] as f64 / 255.0,
        b: c[2] as f64 / 255.0,
        a,
    }
}

fn at(x: f32, y: f32, z: f64) -> Pose {
    Pose {
        position: Vector3 {
            x: x as f64,
            y: y as f64,
            z,
        },
        orientation: Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        },
    }
}

/// The arena's current state as one scene entity named `arena`: walls, goals (flat cylinders
/// of radius δ), objects (cubes; held ones drawn taller), the agent (a sphere) and possession
/// joints (lines).
pub fn scene_update(arena: &Arena, log_time_ns: u64) -> SceneUpdate {
    let cfg = arena.config();
    let e = cfg.half_size;
    let th = cfg.wall_thickness;
    let wall = rgb([70, 70, 70], 1.0);
    let mut cubes = vec![];
    for (x, y, sx, sy) in [
        (0.0, e + th / 2.0, 2.0 * (e + th), th),
        (0.0, -e - th / 2.0, 2.0 * (e + th), th),
        (e + th / 2.0, 0.0, th, 2.0 * (e + th)),
        (-e - th / 2.0, 0.0, th, 2.0 * (e + th)),
    ] {
        cubes.push(CubePrimitive {
            pose: at(x, y, 0.25),
            size: Vector3 {
                x: sx as f64,
                y: sy as f64,
                z: 0.5,
            },
            color: wall,
        });
    }
    let agent = arena.agent_position();
    let mut lines = vec![];
    for (i, o) in cfg.objects.iter().enumerate() {
        let [x, y] = arena.object_position(i);
        let held = arena.is_held(i);
        let h = 2.0 * o.half_size as f64;
        let z = if held { 1.0 } else { 0.6 };
        cubes.push(CubePrimitive {
            pose: at(x, y, z / 2.0),
            size: Vector3 { x: h, y: h, z },
            color: rgb(task_color(arena, i + 1), 1.0),
        });
        if held {
            lines.push(LinePrimitive {
                kind: 2,
                pose: at(0.0, 0.0, 0.0),
                thickness: 0.08,
                scale_invariant: false,
                points: vec![
                    Vector3 {
                        x: agent[0] as f64,
                        y: agent[1] as f64,
                        z: 0.8,
                    },
                    Vector3 {
                        x: x as f64,
                        y: y as f64,
                        z: 0.8,
                    },
                ],
                color: rgb([20, 20, 20], 1.0),
                colors: vec![],
                indices: vec![],
            });
        }
    }
    let cylinders = (0..arena.tasks().len())
        .map(|t| {
            let g = arena.goal(t);
            let d = 2.0 * arena.tasks()[t].delta as f64;
            CylinderPrimitive {
                pose: at(g[0], g[1], 0.01),
                size: Vector3 {
                    x: d,
                    y: d,
                    z: 0.02,
                },
                bottom_scale: 1.0,
                top_scale: 1.0,
                color: rgb(task_color(arena, t), 0.35),
            }
        })
        .collect();
    let r = 2.0 * cfg.agent.radius as f64;
    let spheres = vec![SpherePrimitive {
        pose: at(agent[0], agent[1], r / 2.0),
        size: Vector3 { x: r, y: r, z: r },
        color: rgb([40, 90, 200], 1.0),
    }];
    let ts = Time::from_nanos(log_time_ns);
    SceneUpdate {
        deletions: vec![],
        entities: vec![SceneEntity {
            timestamp: ts,
            frame_id: "arena".into(),
            id: "arena".into(),
            lifetime: Time { sec: 0, nsec: 0 },
            frame_locked: false,
            cubes,
            spheres,
            cylinders,
            lines,
        }],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cwyc_core::record::{McapLog, read_messages};

    #[test]
    fn scenes_are_logged_as_foxglove_scene_updates() {
        let mut arena = Arena::from_preset("tool-use").unwrap();
        arena.reset(2).unwrap();
        let dir = std::env::temp_dir().join(format!("cwyc-scene-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("scene.mcap");
        let mut log = McapLog::create(&path, 10).unwrap();
        let ch = log
            .channel::<SceneUpdate>("/arena/scene", "foxglove.SceneUpdate")
            .unwrap();
        for t in 0..5u64 {
            arena.step(&[1.0, 0.5]).unwrap();
            log.write(ch, t * 50_000_000, &scene_update(&arena, t * 50_000_000))
                .unwrap();
        }
        log.finish().unwrap();
        let (msgs, complete) = read_messages(&path).unwrap();
        assert!(complete && msgs.len() == 5);
        assert_eq!(msgs[0].schema, "foxglove.SceneUpdate");
        let e = &msgs[4].json["entities"][0];
        assert_eq!(
            e["cubes"].as_array().unwrap().len(),
            4 + 4,
            "walls and objects"
        );
        let [ax, ay] = arena.agent_position();
        assert!(
            (e["spheres"][0]["pose"]["position"]["x"].as_f64().unwrap() - ax as f64).abs() < 1e-6
        );
        assert!(
            (e["spheres"][0]["pose"]["position"]["y"].as_f64().unwrap() - ay as f64).abs() < 1e-6
        );
        assert_eq!(
            e["cylinders"].as_array().unwrap().len(),
            5,
            "one goal per task"
        );
        assert_eq!(e["timestamp"]["nsec"], 200_000_000);
        let _ = std::fs::remove_dir_all(dir);
    }
}
