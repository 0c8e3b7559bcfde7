//! What a run reports: one [`MetricsRow`] per evaluation (`metrics.csv`), the best and last
//! checkpoints' figures, and the [`Summary`] (`summary.json`).

use std::path::Path;

use crate::algo::Losses;
use crate::error::TrainError;
use crate::state::write_atomic;

/// One row of `metrics.csv`: the protocol's counters, the evaluation, the policy's loss, then
/// the method's own columns (its second loss and its gate's thresholds, named for what they are,
/// e.g. `aim.beta`, `ensemble_dagger.chi`), then the wall time.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MetricsRow {
    pub expert_involved_steps: u64,
    pub expert_data: u64,
    pub total_steps: u64,
    pub episodes: u64,
    /// Overall: expert data / total steps so far.
    pub intervention_rate: f64,
    /// Expert-controlled share of the steps since the previous row.
    pub window_intervention_rate: f64,
    pub success_rate: f64,
    pub mean_return: f64,
    pub mean_length: f64,
    /// Mean route completion of the evaluation (driving only).
    pub route_completion: Option<f64>,
    /// Mean episode cost of the evaluation.
    pub mean_cost: f64,
    /// Share of evaluation episodes with a crash (driving only).
    #[serde(default)]
    pub crash_rate: Option<f64>,
    /// Mean BC loss (PVP's TD3 actor: -mean Q) since the previous row.
    pub policy_loss: Option<f64>,
    /// The method's columns, by name, in the method's order.
    pub method: Vec<(String, Option<f64>)>,
    pub wall_s: f64,
}

const FIXED: &str = "expert_involved_steps,expert_data,total_steps,episodes,intervention_rate,window_intervention_rate,success_rate,mean_return,mean_length,route_completion,mean_cost,crash_rate,policy_loss";

impl MetricsRow {
    /// The CSV header of this row's columns.
    pub fn header(&self) -> String {
        let mut h = String::from(FIXED);
        for (name, _) in &self.method {
            h.push(',');
            h.push_str(name);
        }
        h.push_str(",wall_s");
        h
    }

    /// The row as a CSV line (empty cells for values not set).
    pub fn csv(&self) -> String {
        let o = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
        let mut line = format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{}",
            self.expert_involved_steps,
            self.expert_data,
            self.total_steps,
            self.episodes,
            self.intervention_rate,
            self.window_intervention_rate,
            self.success_rate,
            self.mean_return,
            self.mean_length,
            o(self.route_completion),
            self.mean_cost,
            o(self.crash_rate),
            o(self.policy_loss),
        );
        for (_, v) in &self.method {
            line.push(',');
            line.push_str(&o(*v));
        }
        line.push_str(&format!(",{:.3}", self.wall_s));
        line
    }

    /// The value of a method column.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.method.iter().find(|(n, _)| n == name).and_then(|(_, v)| *v)
    }
}

/// Rewrites `dir/metrics.csv` with all rows (atomically).
pub fn write_metrics(dir: &Path, rows: &[MetricsRow]) -> Result<(), TrainError> {
    let mut text = rows.first().map(MetricsRow::header).unwrap_or_else(|| format!("{FIXED},wall_s"));
    text.push('\n');
    for r in rows {
        text.push_str(&r.csv());
        text.push('\n');
    }
    write_atomic(&dir.join("metrics.csv"), text.as_bytes())
}

/// Running means of the losses between two rows.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossMeans {
    policy: (f64, u64),
    proxy_q: (f64, u64),
}

impl LossMeans {
    pub fn add(&mut self, l: Losses) {
        if let Some(p) = l.policy {
            self.policy.0 += p as f64;
            self.policy.1 += 1;
        }
        if let Some(q) = l.proxy_q {
            self.proxy_q.0 += q as f64;
            self.proxy_q.1 += 1;
        }
    }

    /// The means since the last call (policy, the method's second loss), and a reset.
    pub fn take(&mut self) -> (Option<f64>, Option<f64>) {
        let m = |(s, n): (f64, u64)| (n > 0).then(|| s / n as f64);
        let out = (m(self.policy), m(self.proxy_q));
        *self = Self::default();
        out
    }
}

/// Figures of a checkpoint in the summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CheckpointFigures {
    pub success_rate: f64,
    pub mean_return: f64,
    pub mean_length: f64,
    /// Mean route completion (driving only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub route_completion: Option<f64>,
    /// Mean episode cost.
    #[serde(default)]
    pub mean_cost: f64,
    /// Expert-involved steps when the checkpoint was taken.
    pub expert_involved_steps: u64,
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Summary {
    pub method: String,
    pub env: String,
    pub seed: u64,
    pub expert_involved_steps: u64,
    pub expert_data: u64,
    pub total_steps: u64,
    pub intervention_rate: f64,
    pub takeovers: u64,
    pub episodes: u64,
    pub best: CheckpointFigures,
    pub last: CheckpointFigures,
    /// Intervention rate (expert-controlled share) in each quarter of the steps after warm-up.
    pub intervention_rate_quarters: [f64; 4],
    pub wall_s: f64,
}

/// The intervention rate in each quarter of the steps after the warm-up, from the per-step
/// control log (bit 0: expert acted; bit 2: during warm-up).
pub fn quarters(control_log: &[u8]) -> [f64; 4] {
    let after: Vec<u8> = control_log.iter().copied().filter(|c| c & 4 == 0).collect();
    let mut quarters = [0.0; 4];
    for (q, slot) in quarters.iter_mut().enumerate() {
        let (a, b) = (after.len() * q / 4, after.len() * (q + 1) / 4);
        if b > a {
            *slot = after[a..b].iter().filter(|&&c| c & 1 == 1).count() as f64 / (b - a) as f64;
        }
    }
    quarters
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_row_writes_its_own_header_and_line() {
        let r = MetricsRow {
            expert_involved_steps: 100,
            expert_data: 40,
            total_steps: 200,
            episodes: 3,
            intervention_rate: 0.2,
            window_intervention_rate: 0.1,
            success_rate: 0.5,
            mean_return: 0.25,
            mean_length: 30.0,
            route_completion: None,
            mean_cost: 0.0,
            crash_rate: None,
            policy_loss: Some(0.5),
            method: vec![("aim.proxy_q_loss".into(), Some(0.125)), ("aim.beta".into(), None)],
            wall_s: 1.23456,
        };
        assert_eq!(r.header().split(',').count(), r.csv().split(',').count());
        assert!(r.header().ends_with("policy_loss,aim.proxy_q_loss,aim.beta,wall_s"), "{}", r.header());
        assert!(r.csv().ends_with(",0.5,0.125,,1.235"), "{}", r.csv());
        assert_eq!(r.get("aim.proxy_q_loss"), Some(0.125));
    }

    #[test]
    fn quarters_count_expert_steps_after_the_warm_up() {
        // 2 warm-up steps, then 8: quarters of 2 steps.
        let log = [7, 7, 1, 1, 0, 1, 0, 0, 0, 1];
        assert_eq!(quarters(&log), [1.0, 0.5, 0.0, 0.5]);
    }
}
