//! The sweep's report: `sweep.md` (a table per protocol, the best k, every cell)
//! and the panels of `sweep.png`, written with `sweep.json` next to them.

use super::spec::{bank_name, Aggregate, SweepSummary};
use crate::config::ModelKind;
use crate::error::TrainError;
use crate::plots::{self, Panel, SweepLine};
use raid_schemas::{short_id, Protocol};
use raid_store::Store;

/// Writes `sweep.json`, `sweep.md` and `sweep.png`; returns the markdown.
pub(crate) async fn write_summary(
    store: &Store,
    dir: &str,
    summary: &SweepSummary,
) -> Result<String, TrainError> {
    let markdown = markdown(summary);
    let png = plots::sweep(&plot_panels(summary))?;
    store
        .put_object(
            &format!("{dir}/sweep.json"),
            serde_json::to_vec_pretty(summary).expect("summary serialises"),
        )
        .await?;
    store
        .put_object(&format!("{dir}/sweep.md"), markdown.clone().into_bytes())
        .await?;
    store.put_object(&format!("{dir}/sweep.png"), png).await?;
    Ok(markdown)
}

/// A legend entry: model and protocol.
fn line_label(m: ModelKind, p: Protocol) -> String {
    let protocol = if p == Protocol::Paper {
        "PAPER, leaky"
    } else {
        "honest"
    };
    format!("{m} ({protocol})")
}

/// One line per (protocol, model) through `xs`, each point from `point`.
fn lines_over<'a>(
    s: &'a SweepSummary,
    xs: &[usize],
    point: impl Fn(Protocol, ModelKind, usize) -> Option<&'a Aggregate>,
) -> Vec<SweepLine> {
    let mut lines = Vec::new();
    for &p in &s.spec.protocols {
        for &m in &s.spec.models {
            let points: Vec<(f64, f64, f64)> = xs
                .iter()
                .filter_map(|&x| point(p, m, x).map(|a| (x as f64, a.mean, a.sd)))
                .collect();
            if !points.is_empty() {
                lines.push(SweepLine {
                    label: line_label(m, p),
                    points,
                    dashed: p == Protocol::Paper,
                });
            }
        }
    }
    lines
}

/// `sweep.png`'s panels: val MSE vs N at the reference k, and (when several k
/// are swept) val MSE vs k at the largest N, `direct` flat across k.
fn plot_panels(s: &SweepSummary) -> Vec<Panel> {
    let spec = &s.spec;
    let what = format!("{} / {}", spec.dataset, short_id(spec.encoder_id.as_str()));
    let y = "val MSE (z-scored actions)".to_string();
    let k = s.reference_k();
    let mut panels = vec![Panel {
        title: format!("val MSE vs demos at k={k}: {what}"),
        desc: ("demos (N)".into(), y.clone()),
        lines: lines_over(s, &spec.demos, |p, m, n| s.at(p, m, k, n)),
    }];
    if spec.ks.len() > 1 {
        let n = *spec.demos.iter().max().expect("demos checked non-empty");
        panels.push(Panel {
            title: format!("val MSE vs k at N={n}: {what}"),
            desc: ("neighbours per query (k)".into(), y),
            lines: lines_over(s, &spec.ks, |p, m, k| s.at(p, m, k, n)),
        });
    }
    panels
}

/// `sweep.md`: one table per protocol, (model, k) as rows, N as columns, the
/// best k of each model per N, and every cell.
pub fn markdown(s: &SweepSummary) -> String {
    let mut md = format!(
        "# Sweep {}\n\nDataset `{}`, encoder `{}`, seeds {:?}, k {:?}, {} epochs, batch {}, lr {}; \
         validation MSE on z-scored actions (mean ± sd over seeds). `direct` reads no neighbours, \
         so it runs at the first k only.\n",
        s.id,
        s.spec.dataset,
        s.spec.encoder_id,
        s.spec.seeds,
        s.spec.ks,
        s.spec.train.epochs,
        s.spec.train.batch,
        s.spec.train.lr
    );
    for &p in &s.spec.protocols {
        md.push_str(&format!("\n## {}\n\n{}\n\n| model | k |", p, p.label()));
        for n in &s.spec.demos {
            md.push_str(&format!(" N={n} |"));
        }
        md.push_str("\n|---|---|");
        md.push_str(&"---|".repeat(s.spec.demos.len()));
        md.push('\n');
        for &m in &s.spec.models {
            for &k in s.spec.ks_of(m) {
                let shown = if m.reads_neighbours() {
                    k.to_string()
                } else {
                    "–".into()
                };
                md.push_str(&format!("| {m} | {shown} |"));
                for &n in &s.spec.demos {
                    match s.at(p, m, k, n) {
                        Some(a) => md.push_str(&format!(" {:.3} ± {:.3} |", a.mean, a.sd)),
                        None => md.push_str(" – |"),
                    }
                }
                md.push('\n');
            }
        }
        if s.spec.ks.len() > 1 {
            md.push_str(&best_k_lines(s, p));
        }
        md.push_str("\nBanks: ");
        let banks: Vec<String> = s
            .spec
            .demos
            .iter()
            .filter_map(|&n| {
                s.table
                    .iter()
                    .find(|a| a.protocol == p && a.demos == n)
                    .map(|a| {
                        format!(
                            "N={n} `{}@{}`",
                            bank_name(&s.spec.dataset, p, n),
                            short_id(&a.bank_id)
                        )
                    })
            })
            .collect();
        md.push_str(&banks.join(", "));
        md.push('\n');
    }
    md.push_str("\n## Cells\n\n| protocol | N | model | k | seed | val MSE | bank id | run |\n|---|---|---|---|---|---|---|---|\n");
    for c in &s.cells {
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} | {:.4} | {} | {} |\n",
            c.protocol,
            c.demos,
            c.model,
            c.k,
            c.seed,
            c.val_mse,
            short_id(&c.bank_id),
            c.run_id
        ));
    }
    md
}

/// The lowest-mean k of every neighbour-reading model at each N, under `p`.
fn best_k_lines(s: &SweepSummary, p: Protocol) -> String {
    let mut out = String::from("\nBest k (lowest mean):");
    for &m in s.spec.models.iter().filter(|m| m.reads_neighbours()) {
        let best: Vec<String> = s
            .spec
            .demos
            .iter()
            .filter_map(|&n| {
                s.spec
                    .ks
                    .iter()
                    .filter_map(|&k| s.at(p, m, k, n))
                    .min_by(|a, b| a.mean.total_cmp(&b.mean))
                    .map(|a| format!("N={n} k={}", a.k))
            })
            .collect();
        out.push_str(&format!(" {m}: {};", best.join(", ")));
    }
    out.pop();
    out.push('\n');
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TrainConfig;
    use crate::sweep::spec::{aggregate, Cell, SweepSpec};
    use raid_schemas::{Alignment, EncoderId};

    fn cell(p: Protocol, n: usize, m: ModelKind, seed: u64, v: f64) -> Cell {
        Cell {
            protocol: p,
            demos: n,
            model: m,
            k: 3,
            seed,
            bank_name: "b".into(),
            bank_id: "f".repeat(64),
            run_id: format!("r{seed}"),
            val_mse: v,
        }
    }

    #[test]
    fn aggregates_are_mean_and_sample_sd_and_markdown_has_every_cell() {
        let cells = vec![
            cell(Protocol::Honest, 25, ModelKind::Raid, 1, 0.4),
            cell(Protocol::Honest, 25, ModelKind::Raid, 2, 0.6),
            cell(Protocol::Paper, 25, ModelKind::Raid, 1, 0.1),
        ];
        let t = aggregate(&cells);
        assert_eq!(t.len(), 2);
        let h = t.iter().find(|a| a.protocol == Protocol::Honest).unwrap();
        assert!((h.mean - 0.5).abs() < 1e-12 && (h.sd - 0.02f64.sqrt()).abs() < 1e-12);
        let spec = SweepSpec {
            dataset: "d".into(),
            encoder_id: EncoderId::from_stored("e"),
            camera: "agentview".into(),
            alignment: Alignment::Next,
            demos: vec![25],
            seeds: vec![1, 2],
            models: vec![ModelKind::Raid],
            ks: vec![3],
            protocols: vec![Protocol::Honest, Protocol::Paper],
            val_fraction: 0.2,
            split_seed: 0,
            train: TrainConfig::default(),
        };
        let s = SweepSummary {
            id: spec.id(),
            spec,
            cells,
            table: t,
        };
        let md = markdown(&s);
        assert!(md.contains("| raid | 3 | 0.500 ± 0.141 |"), "{md}");
        assert!(md.contains("PAPER"), "paper protocol is labelled");
        assert_eq!(
            md.matches("| r1 |").count() + md.matches("| r2 |").count(),
            3
        );
    }

    #[test]
    fn a_k_sweep_has_a_row_per_k_runs_direct_once_and_draws_a_k_panel() {
        let spec = SweepSpec {
            dataset: "d".into(),
            encoder_id: EncoderId::from_stored("e"),
            camera: "agentview".into(),
            alignment: Alignment::Next,
            demos: vec![10, 20],
            seeds: vec![1],
            models: vec![ModelKind::RaidSa, ModelKind::Direct],
            ks: vec![1, 5],
            protocols: vec![Protocol::Honest],
            val_fraction: 0.2,
            split_seed: 0,
            train: TrainConfig::default(),
        };
        assert_eq!(spec.ks_of(ModelKind::RaidSa), &[1, 5]);
        assert_eq!(spec.ks_of(ModelKind::Direct), &[1]);
        let mut cells = Vec::new();
        for n in [10, 20] {
            let later = if n == 20 { 0.125 } else { 0.0 };
            for (k, v) in [(1, 0.75), (5, 0.5)] {
                cells.push(Cell {
                    k,
                    ..cell(Protocol::Honest, n, ModelKind::RaidSa, 1, v + later)
                });
            }
            cells.push(Cell {
                k: 1,
                ..cell(Protocol::Honest, n, ModelKind::Direct, 1, 0.5)
            });
        }
        let s = SweepSummary {
            id: spec.id(),
            table: aggregate(&cells),
            spec,
            cells,
        };
        assert_eq!(s.reference_k(), 1);
        assert_eq!(
            s.at(Protocol::Honest, ModelKind::Direct, 5, 10)
                .unwrap()
                .mean,
            0.5
        );
        let md = markdown(&s);
        assert!(
            md.contains("| raid-sa | 1 | 0.750 ± 0.000 | 0.875 ± 0.000 |"),
            "{md}"
        );
        assert!(
            md.contains("| raid-sa | 5 | 0.500 ± 0.000 | 0.625 ± 0.000 |"),
            "{md}"
        );
        assert!(
            md.contains("| direct | – | 0.500 ± 0.000 | 0.500 ± 0.000 |"),
            "{md}"
        );
        assert!(
            md.contains("Best k (lowest mean): raid-sa: N=10 k=5, N=20 k=5\n"),
            "{md}"
        );
        assert!(
            md.contains("| honest | 20 | raid-sa | 5 | 1 | 0.6250 |"),
            "{md}"
        );
        let panels = plot_panels(&s);
        assert_eq!(panels.len(), 2);
        assert!(
            panels[1].title.contains("vs k at N=20"),
            "{}",
            panels[1].title
        );
        let k_axis: Vec<Vec<(f64, f64, f64)>> =
            panels[1].lines.iter().map(|l| l.points.clone()).collect();
        assert_eq!(k_axis[0], vec![(1.0, 0.875, 0.0), (5.0, 0.625, 0.0)]);
        assert_eq!(
            k_axis[1],
            vec![(1.0, 0.5, 0.0), (5.0, 0.5, 0.0)],
            "direct is flat"
        );
    }
}
