//! `cwyc reachability`: the paper's Fig. 4(b), the success rate of bringing a task's object to
//! each point of a grid over the arena, from the same random start states for every point.
//!
//! Grid points are cell centres of an `N × N` grid over the agent's subgoal bounds of the
//! task's goal coordinates (`±(half_size − goal_margin·δ)` on the arena); every
//! point is tried from `starts` start states (episode seeds from the run's `reachability`
//! stream), with the final task forced and its goal replaced by the point, planner and goal
//! proposal as learned, policies acting by their modes.

use std::path::Path;

use crate::Arena;
use cwyc_core::Rng;
use cwyc_core::rng::{derive_seed, tag};
use serde::Serialize;

use crate::ArenaConfig;
use cwyc_core::experiment::eval::Loaded;
use cwyc_core::experiment::{Error, Result};
use cwyc_core::{RolloutJob, RolloutSpec};

/// The reachability map.
#[derive(Clone, Debug, Serialize)]
pub struct ReachabilityMap {
    /// The task.
    pub task: String,
    /// Env steps of the checkpoint.
    pub env_steps: u64,
    /// Grid points per side.
    pub grid: usize,
    /// Start states per point.
    pub starts: usize,
    /// Point x coordinates (columns).
    pub xs: Vec<f32>,
    /// Point y coordinates (rows, bottom to top).
    pub ys: Vec<f32>,
    /// `success[row][col]`: fraction of starts from which the object reached the point.
    pub success: Vec<Vec<f64>>,
    /// Mean over the grid.
    pub coverage: f64,
}

/// Largest grid side of [`reachability`] (its PNG is 24 px per point).
pub const MAX_GRID: usize = 100;
/// Most start states per grid point.
pub const MAX_STARTS: usize = 1000;

/// Computes the map for `task`.
///
/// # Errors
/// [`Error::Config`] for an unknown task or a zero grid/start count; a rollout's error.
pub fn reachability(
    loaded: &Loaded<ArenaConfig>,
    task: &str,
    grid: usize,
    starts: usize,
    threads: usize,
) -> Result<ReachabilityMap> {
    let names = loaded.agent.task_names();
    let Some(ti) = names.iter().position(|n| n == task) else {
        return Err(Error::config(
            "task",
            format!("unknown task `{task}` (tasks: {})", names.join(", ")),
        ));
    };
    if !(1..=MAX_GRID).contains(&grid) {
        return Err(Error::config(
            "grid",
            format!("must be in 1..={MAX_GRID}, got {grid}"),
        ));
    }
    if !(1..=MAX_STARTS).contains(&starts) {
        return Err(Error::config(
            "starts",
            format!("must be in 1..={MAX_STARTS}, got {starts}"),
        ));
    }
    let cfg = &loaded.config;
    // The cells cover the agent's own subgoal bounds of the task's goal coordinates.
    let axis = |j: usize| -> Result<Vec<f32>> {
        let d = loaded.agent.tasks()[ti].goal_space.indices[j];
        let [lo, hi] = loaded
            .agent
            .goal_bounds()
            .range(d)
            .filter(|r| r.iter().all(|v| v.is_finite()))
            .ok_or_else(|| Error::config("task", format!("`{task}` has an unbounded goal")))?;
        Ok((0..grid)
            .map(|i| lo + (i as f32 + 0.5) * ((hi - lo) / grid as f32))
            .collect())
    };
    let (xs, ys) = (axis(0)?, axis(1)?);
    let seed = cfg.seed;
    let jobs_all: Vec<(usize, usize, usize)> = (0..grid)
        .flat_map(|r| (0..grid).flat_map(move |c| (0..starts).map(move |s| (r, c, s))))
        .collect();
    let batch = (threads.max(1) * 8).min(jobs_all.len());
    let mut arenas: Vec<Arena> = (0..batch)
        .map(|_| Arena::new(cfg.env.clone()))
        .collect::<std::result::Result<_, _>>()?;
    let mut hits = vec![vec![0usize; grid]; grid];
    for chunk in jobs_all.chunks(batch) {
        let jobs = chunk
            .iter()
            .map(|&(r, c, s)| {
                let spec = RolloutSpec {
                    final_task: Some(ti),
                    final_goal: Some(vec![xs[c], ys[r]]),
                    deterministic: true,
                    ..RolloutSpec::default()
                };
                let env_seed = derive_seed(seed, &[tag("reachability"), s as u64]);
                let rng = Rng::derive(
                    seed,
                    &[tag("reachability/act"), r as u64, c as u64, s as u64],
                );
                RolloutJob {
                    env_seed,
                    rng,
                    spec,
                }
            })
            .collect();
        let eps = loaded.agent.collect(&mut arenas, jobs, threads)?;
        for (&(r, c, _), ep) in chunk.iter().zip(&eps) {
            if ep.rollout.final_success() {
                hits[r][c] += 1;
            }
        }
    }
    let success: Vec<Vec<f64>> = hits
        .iter()
        .map(|row| row.iter().map(|&h| h as f64 / starts as f64).collect())
        .collect();
    let coverage = success.iter().flatten().sum::<f64>() / (grid * grid) as f64;
    Ok(ReachabilityMap {
        task: task.into(),
        env_steps: loaded.progress.env_steps,
        grid,
        starts,
        xs,
        ys,
        success,
        coverage,
    })
}

/// A colour for a success rate in `[0, 1]`: dark blue (0) through teal to yellow (1), a
/// perceptually ordered ramp like viridis.
fn ramp(v: f64) -> [u8; 3] {
    const STOPS: [[f64; 3]; 5] = [
        [68.0, 1.0, 84.0],
        [59.0, 82.0, 139.0],
        [33.0, 145.0, 140.0],
        [94.0, 201.0, 98.0],
        [253.0, 231.0, 37.0],
    ];
    let x = v.clamp(0.0, 1.0) * 4.0;
    let i = (x.floor() as usize).min(3);
    let f = x - i as f64;
    let mut out = [0u8; 3];
    for (k, o) in out.iter_mut().enumerate() {
        *o = (STOPS[i][k] + f * (STOPS[i + 1][k] - STOPS[i][k])).round() as u8;
    }
    out
}

/// Writes the map as a PNG heat map (`cell` pixels per grid point, y up).
///
/// # Errors
/// [`Error::Io`] if the file cannot be written.
pub fn save_png(map: &ReachabilityMap, path: &Path, cell: u32) -> Result<()> {
    let n = map.grid as u32;
    let img = image::RgbImage::from_fn(n * cell, n * cell, |x, y| {
        let col = (x / cell) as usize;
        let row = (n - 1 - y / cell) as usize;
        image::Rgb(ramp(map.success[row][col]))
    });
    img.save(path).map_err(|e| Error::Io {
        path: path.to_path_buf(),
        source: std::io::Error::other(e),
    })
}
