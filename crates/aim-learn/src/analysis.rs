//! Analyses of a finished run's data, for `aim report`: how good the expert data a method
//! collected is (BC from scratch on it), and how fast its agent aligns with the expert (an AIM
//! proxy value trained on its buffers). Both read the run's resumable state: B_h, B_r and the
//! per-step control log that orders them in time.

use std::path::Path;

use aim_envs::rng::{splitmix64, Pcg64};

use crate::agent::{Policy, QNet};
use crate::algo::aim::aim_labels;
use crate::buffer::{sample_indices, Batch, Buffer};
use crate::config::Resolved;
use crate::error::TrainError;
use crate::eval::evaluate;

/// A run's buffers in time order.
pub struct RunData {
    pub cfg: Resolved,
    pub human: Buffer,
    pub novice: Buffer,
    /// Per step: bit 0 expert acted (the step is the next row of B_h, else of B_r), bit 1 expert
    /// involved, bit 2 during warm-up.
    pub control_log: Vec<u8>,
}

/// Reads the run in `dir` (its `config.toml` and `state/`).
pub fn load(dir: &Path) -> Result<RunData, TrainError> {
    let cfg = crate::train::load_config(dir)?;
    let (cfg, human, novice, control_log) = crate::train::saved_buffers(&cfg, dir)?;
    Ok(RunData { cfg, human, novice, control_log })
}

impl RunData {
    /// Rows of B_h collected after the warm-up, in the order they were collected.
    pub fn expert_rows_after_warm_up(&self) -> Vec<usize> {
        let mut k = 0;
        let mut out = Vec::new();
        for &c in &self.control_log {
            if c & 1 == 1 {
                if c & 4 == 0 {
                    out.push(k);
                }
                k += 1;
            }
        }
        out
    }
}

/// Data quality: for each size T, pi_r trained from scratch by BC (`grad_steps` Adam steps on
/// minibatches of the run's batch size) on the first T expert samples the run collected after its
/// warm-up (`with_warm_up`: counting from the run's first, warm-up included), then evaluated
/// alone on `episodes` of the run's evaluation episodes. Sizes above what the run collected are
/// skipped. Returns (T, success rate, mean return).
pub fn data_quality(run: &RunData, sizes: &[usize], grad_steps: usize, episodes: u64, with_warm_up: bool) -> Result<Vec<(usize, f64, f64)>, TrainError> {
    let rows: Vec<usize> = if with_warm_up { (0..run.human.len()).collect() } else { run.expert_rows_after_warm_up() };
    let cfg = &run.cfg;
    let mut env = aim_envs::make_with(cfg.env_id(), &cfg.eval_env)?;
    let mut out = Vec::new();
    for &t in sizes.iter().filter(|&&t| t > 0 && t <= rows.len()) {
        let mut policy = Policy::new(&cfg.spaces, cfg.methods.lr, splitmix64(cfg.seed ^ 0xDA7A ^ t as u64));
        let mut rng = Pcg64::from_seed(splitmix64(cfg.seed ^ 0xB0C ^ t as u64));
        let prefix = &rows[..t];
        for _ in 0..grad_steps {
            let idx: Vec<usize> = sample_indices(t, cfg.batch_size, &mut rng).into_iter().map(|i| prefix[i]).collect();
            let mut b = Batch::default();
            run.human.gather_into(&idx, &mut b);
            policy.bc_step(&b.obs, &b.actions);
        }
        let r = evaluate(&mut *env, &policy, &cfg.spaces, episodes, cfg.eval_seed_start)?;
        out.push((t, r.success_rate, r.mean_return));
    }
    Ok(out)
}

/// The proxy value over training: at `points` evenly spaced steps c of the run, an AIM proxy
/// Q^I trained from scratch on the B_h collected up to c (J_AIM, Eq. 3: Q(s, a_h) -> -1, and
/// Q(s, a_r) -> +1 where f(a_r, a_h) = 1, with the a_r the agent proposed then; `fit_steps`
/// Adam steps), and its mean on the agent's proposals Q^I(s, a_r) over the steps since the
/// previous point (both buffers). Falls as the agent comes to act as the expert would. Returns
/// (c, mean Q^I(s, a_r)). Minibatches of at most 256 samples (the run's batch size if smaller).
pub fn proxy_value(run: &RunData, points: usize, fit_steps: usize) -> Vec<(u64, f64)> {
    let cfg = &run.cfg;
    let spaces = &cfg.spaces;
    let (discrete, eps) = (spaces.discrete(), cfg.methods.expert_eps);
    let ad = spaces.act_dim;
    // Each step's (buffer, row) in time order.
    let (mut h, mut r) = (0usize, 0usize);
    let order: Vec<(bool, usize)> = run
        .control_log
        .iter()
        .map(|&c| {
            if c & 1 == 1 {
                h += 1;
                (true, h - 1)
            } else {
                r += 1;
                (false, r - 1)
            }
        })
        .collect();
    let n = order.len();
    let mut out = Vec::new();
    if n == 0 || points == 0 {
        return out;
    }
    let mut prev = 0usize;
    for p in 1..=points {
        let c = n * p / points;
        if c <= prev {
            continue;
        }
        let human_rows: Vec<usize> = order[..c].iter().filter(|(e, _)| *e).map(|(_, i)| *i).collect();
        if human_rows.is_empty() {
            prev = c;
            continue;
        }
        let mut q = QNet::new(spaces, cfg.methods.lr, splitmix64(cfg.seed ^ 0x9A1 ^ c as u64));
        let mut rng = Pcg64::from_seed(splitmix64(cfg.seed ^ 0x51 ^ c as u64));
        let b = cfg.batch_size.min(256);
        let w = 1.0 / b as f32;
        for _ in 0..fit_steps {
            let idx: Vec<usize> = sample_indices(human_rows.len(), b, &mut rng).into_iter().map(|i| human_rows[i]).collect();
            let mut batch = Batch::default();
            run.human.gather_into(&idx, &mut batch);
            let mut labels = Vec::with_capacity(2 * b);
            for i in 0..batch.len() {
                let a_h = &batch.actions[i * ad..(i + 1) * ad];
                let a_r = &batch.agent_actions[i * ad..(i + 1) * ad];
                labels.extend(aim_labels(i, a_h, a_r, eps, discrete, w));
            }
            q.fit(&batch.obs, &labels);
        }
        // Q^I(s, a_r) on the steps (prev, c].
        let mut obs = Vec::new();
        let mut acts = Vec::new();
        for &(expert, i) in &order[prev..c] {
            let buf = if expert { &run.human } else { &run.novice };
            obs.extend_from_slice(&buf.obs[i * buf.obs_dim..(i + 1) * buf.obs_dim]);
            acts.extend_from_slice(&buf.agent_actions[i * ad..(i + 1) * ad]);
        }
        let vals = q.q(&obs, &acts);
        out.push((c as u64, vals.iter().map(|&v| v as f64).sum::<f64>() / vals.len().max(1) as f64));
        prev = c;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::MethodKind;
    use crate::train::test_support::tiny;

    #[test]
    fn a_runs_expert_data_trains_bc_and_a_proxy_value() {
        let dir = tempfile::tempdir().unwrap();
        let run_dir = dir.path().join("r");
        let s = crate::train::start(tiny(MethodKind::Aim, 3), &run_dir, &mut |_| true).unwrap();
        let run = load(&run_dir).unwrap();
        assert_eq!(run.control_log.len() as u64, s.total_steps);
        assert_eq!(run.human.len() as u64, s.expert_data);
        let rows = run.expert_rows_after_warm_up();
        let warm = run.control_log.iter().filter(|&&c| c & 5 == 5).count();
        assert_eq!(rows.len(), run.human.len() - warm);
        assert!(rows.windows(2).all(|w| w[0] < w[1]));
        let q = data_quality(&run, &[5, 10, 1_000_000], 4, 2, false).unwrap();
        assert_eq!(q.iter().map(|x| x.0).collect::<Vec<_>>(), if rows.len() >= 10 { vec![5, 10] } else { vec![5] });
        assert!(q.iter().all(|x| (0.0..=1.0).contains(&x.1)));
        // With the warm-up, all of B_h: a size between the two counts is trained only then.
        assert!(warm > 0);
        let all = run.human.len();
        assert_eq!(data_quality(&run, &[all], 4, 2, false).unwrap().len(), 0);
        assert_eq!(data_quality(&run, &[all], 4, 2, true).unwrap().iter().map(|x| x.0).collect::<Vec<_>>(), vec![all]);
        let p = proxy_value(&run, 4, 5);
        assert!(!p.is_empty() && p.len() <= 4);
        assert_eq!(p.last().unwrap().0, s.total_steps);
        assert!(p.iter().all(|(_, v)| v.is_finite()));
    }
}
