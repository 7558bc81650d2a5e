//! The task graph B (paper Fig. 3b/c): predecessor probabilities `B(task, ·)` of Eq. S6, as
//! JSON or Graphviz dot.

use serde::Serialize;

use crate::Agent;

/// Edges with a probability below this are left out of the dot drawing (not of the JSON).
const DRAW_BELOW: f64 = 0.05;

/// The task graph of a planner.
#[derive(Clone, Debug, Serialize)]
pub struct Graph {
    /// Task names.
    pub tasks: Vec<String>,
    /// Column labels of `b`: `start`, then the tasks.
    pub columns: Vec<String>,
    /// `B(task, ·)` per task (rows in task order).
    pub b: Vec<Vec<f64>>,
    /// The planner's greedy chain for every task (most probable predecessor until `start`).
    pub greedy_chains: Vec<Vec<String>>,
}

impl Graph {
    /// The graph of `agent`'s planner.
    pub fn of(agent: &Agent) -> Self {
        let tasks = agent.task_names();
        let k = tasks.len();
        let b: Vec<Vec<f64>> = (0..k).map(|i| agent.planner.b_row(i)).collect();
        let mut columns = vec!["start".to_string()];
        columns.extend(tasks.iter().cloned());
        let greedy_chains = (0..k)
            .map(|i| {
                let mut chain = vec![i];
                while chain.len() <= k {
                    let row = &b[chain[0]];
                    let best = (0..row.len())
                        .filter(|&c| c == 0 || !chain.contains(&(c - 1)))
                        .max_by(|&x, &y| row[x].total_cmp(&row[y]).then(y.cmp(&x)))
                        .unwrap_or(0);
                    if best == 0 {
                        break;
                    }
                    chain.insert(0, best - 1);
                }
                chain.iter().map(|&t| tasks[t].clone()).collect()
            })
            .collect();
        Self {
            tasks,
            columns,
            b,
            greedy_chains,
        }
    }

    /// Graphviz dot: an edge `predecessor → task` labelled with `B(task, predecessor)` for
    /// every entry of at least 0.05.
    pub fn to_dot(&self) -> String {
        let mut s = String::from("digraph task_graph {\n  rankdir=LR;\n  start [shape=box];\n");
        for t in &self.tasks {
            s.push_str(&format!("  \"{t}\";\n"));
        }
        for (i, row) in self.b.iter().enumerate() {
            for (c, &p) in row.iter().enumerate() {
                if p >= DRAW_BELOW {
                    s.push_str(&format!(
                        "  \"{}\" -> \"{}\" [label=\"{p:.2}\", penwidth={:.2}];\n",
                        self.columns[c],
                        self.tasks[i],
                        0.5 + 3.0 * p
                    ));
                }
            }
        }
        s.push_str("}\n");
        s
    }

    /// Pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("invariant: a graph serialises")
    }
}
