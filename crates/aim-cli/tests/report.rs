//! `aim report` end to end: a tiny sweep's report builds every figure; bad input is named.

mod common;

use common::aim;

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).to_string()
}

/// Width and height of a PNG file (and that it decodes).
fn png_size(path: &std::path::Path) -> (u32, u32) {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let decoder = png::Decoder::new(std::io::BufReader::new(file));
    let mut reader = decoder.read_info().unwrap_or_else(|e| panic!("{} is not a PNG: {e}", path.display()));
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap_or_else(|e| panic!("{} does not decode: {e}", path.display()));
    // Not a blank picture: several colours.
    let mut colours: Vec<&[u8]> = buf[..info.buffer_size()].chunks(3).step_by(97).collect();
    colours.sort();
    colours.dedup();
    assert!(colours.len() > 5, "{} looks blank", path.display());
    (info.width, info.height)
}

#[test]
fn a_tiny_sweeps_report_has_every_figure_and_lists_a_failed_run() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("tiny.toml");
    std::fs::write(
        &cfg,
        "eval_every = 50\neval_episodes = 2\nbatch_size = 64\n[aim]\nwarmup_trajectories = 1\n[thrifty_dagger]\nwarmup_steps = 20\n[ensemble_dagger]\nwarmup_steps = 20\n",
    )
    .unwrap();
    let sweep = tmp.path().join("sweep");
    let o = aim(&["sweep", "--env", "MetaDrive-Toy-v0", "--methods", "aim,thrifty-dagger,hg-dagger", "--seeds", "0-1", "--budget", "150", "--config", cfg.to_str().unwrap(), "--out", sweep.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    // Sweeps log every step by default.
    assert!(sweep.join("aim__MetaDrive-Toy-v0__0/steps.csv.gz").is_file());
    // One run failed: listed and left out.
    let dead = sweep.join("hg-dagger__MetaDrive-Toy-v0__1");
    std::fs::remove_file(dead.join("summary.json")).unwrap();
    std::fs::write(dead.join("failed.json"), r#"{"reason":"diverged","message":"training diverged at environment step 7"}"#).unwrap();

    let out = tmp.path().join("report");
    let o = aim(&["report", sweep.to_str().unwrap(), "--out", out.to_str().unwrap(), "--data-quality", "--bc-steps", "5", "--episodes", "1", "--proxy-value", "--proxy-steps", "5"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(text(&o.stderr).contains("hg-dagger__MetaDrive-Toy-v0__1: failed: training diverged at environment step 7"), "{}", text(&o.stderr));
    let figures = [
        ("curves.png", (1520, 1136)),
        ("intervention.png", (1520, 616)),
        ("deviation.png", (1300, 650)),
        ("aim_gate.png", (1300, 650)),
        // One panel per traced episode (one or two in so short a run).
        ("uncertainty.png", (1300, 0)),
        ("intervention_map.png", (0, 0)),
        ("proxy_value.png", (1300, 696)),
        ("data_quality.png", (1300, 696)),
    ];
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for (file, size) in figures {
        let got = png_size(&out.join(file));
        if size.1 == 0 && size.0 > 0 {
            assert!(got.0 == size.0 && (got.1 == 520 || got.1 == 990), "{file}: {got:?}");
        } else if size != (0, 0) {
            assert_eq!(got, size, "{file}");
        } else {
            assert!(got.0 >= 900 && got.1 >= 300, "{file}: {got:?}");
        }
        assert!(html.contains(&format!("data-file=\"{file}\" src=\"data:image/png;base64,")), "the HTML embeds {file}");
        assert!(md.contains(&format!("]({file})")), "report.md shows {file}");
    }
    assert!(!md.contains("Figures not drawn"), "{md}");
    assert!(md.contains("hg-dagger__MetaDrive-Toy-v0__1: failed"), "{md}");
    assert!(md.contains("aim sweep --env MetaDrive-Toy-v0 --methods aim,thrifty-dagger,hg-dagger"), "{md}");
    assert!(html.contains("<table>") && html.contains("<td>thrifty-dagger</td>"), "the sweep's table in the HTML");
    // Where the budget went: a row per logged run, its expert-involved steps those of its summary,
    // split into warm-up, takeover and watched steps.
    let budget = md.split("## Where the expert-involved budget went").nth(1).expect("the budget table").split("\n## ").next().unwrap();
    assert!(html.contains("<h2>Where the expert-involved budget went</h2>"), "and in the HTML");
    for (method, seed) in [("aim", 0), ("aim", 1), ("thrifty-dagger", 0), ("thrifty-dagger", 1), ("hg-dagger", 0)] {
        let row = budget.lines().find(|l| l.starts_with(&format!("| {method} | {seed} |"))).unwrap_or_else(|| panic!("no budget row for {method} {seed}: {budget}"));
        let f: Vec<u64> = row.split('|').map(str::trim).skip(4).filter(|c| !c.is_empty()).map(|c| c.parse().unwrap()).collect();
        let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(sweep.join(format!("{method}__MetaDrive-Toy-v0__{seed}/summary.json"))).unwrap()).unwrap();
        assert_eq!(f[0], summary["expert_involved_steps"].as_u64().unwrap(), "{row}");
        assert_eq!(f[0], f[1] + f[2] + f[3], "warm-up + takeover + watched: {row}");
        // HG-DAgger has no warm-up and watches every step it does not act on.
        if method == "hg-dagger" {
            assert!(f[1] == 0 && f[3] > 0, "{row}");
        } else {
            assert!(f[1] > 0 && f[3] == 0, "{row}");
        }
    }
    assert!(!budget.contains("| hg-dagger | 1 |"), "the failed run is left out: {budget}");
    assert!(md.contains("Success per run: ") && md.contains("(after its warm-up)"), "{md}");

    // Data quality over chosen sizes, counting from the first expert sample (warm-up included):
    // AIM's warm-up samples make a size of all of B_h trainable.
    let run = sweep.join("aim__MetaDrive-Toy-v0__0");
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    let all = summary["expert_data"].as_u64().unwrap();
    let out2 = tmp.path().join("report2");
    let sizes = format!("3,{all}");
    let o = aim(&["report", run.to_str().unwrap(), "--out", out2.to_str().unwrap(), "--data-quality", "--bc-steps", "5", "--episodes", "1", "--data-sizes", &sizes, "--data-with-warm-up"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let md2 = std::fs::read_to_string(out2.join("report.md")).unwrap();
    assert!(md2.contains(&format!("--data-sizes {sizes} --data-with-warm-up")), "the command is in the report: {md2}");
    assert!(md2.contains("aim 0: T 3 ") && md2.contains(&format!("T {all} ")) && md2.contains("warm-up included"), "{md2}");
    let o = aim(&["report", run.to_str().unwrap(), "--out", out2.to_str().unwrap(), "--data-quality", "--data-sizes", "0,5"]);
    assert!(!o.status.success() && text(&o.stderr).contains("--data-sizes"), "a size of 0 is refused: {}", text(&o.stderr));
}

#[test]
fn a_run_without_step_logs_gets_the_metrics_figures_and_is_told_how_to_log() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let o = aim(&["train", "--env", "MiniGrid-MultiRoom-N2-S4-v0", "--method", "bc", "--budget", "30", "--eval-every", "15", "--eval-episodes", "2", "--batch-size", "8", "--grad-steps", "1", "--out", run.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(!run.join("steps.csv.gz").exists(), "`aim train` logs steps only with --log-steps");
    let o = aim(&["report", run.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let out = run.join("report");
    png_size(&out.join("curves.png"));
    png_size(&out.join("intervention.png"));
    assert!(!out.join("deviation.png").exists());
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("Figures not drawn") && md.contains("aim train --log-steps"), "{md}");
    assert!(md.contains("| bc | 0 |"), "{md}");
    assert!(!md.contains("Where the expert-involved budget went"), "no step log, no budget table: {md}");
}

#[test]
fn a_directory_that_is_neither_a_run_nor_a_sweep_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let o = aim(&["report", tmp.path().to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("is neither a run directory"), "{}", text(&o.stderr));
    let o = aim(&["report", tmp.path().join("missing").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("is not a directory"), "{}", text(&o.stderr));
    // A sweep with no finished run.
    std::fs::write(tmp.path().join("sweep.toml"), "env = \"MiniGrid-MultiRoom-N2-S4-v0\"\nmethods = [\"bc\"]\nseeds = [0]\nbudget = 10\n").unwrap();
    let o = aim(&["report", tmp.path().to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("has no finished run"), "{}", text(&o.stderr));
}
