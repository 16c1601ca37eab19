//! Per-kernel cost model of the GPU path on a hardware GPU: from a run's real counts
//! ([`RunCounts`]: iterations per scene, neighbours per anchor, lane points per scene), each
//! kernel's FLOPs and device-memory bytes ([`kernels`]), its arithmetic intensity and a roofline
//! prediction for a named card ([`card`]), summed into a predicted time per batch for
//! `smartrefine bench` to print beside the measured one. No hardware GPU has checked it yet.

pub mod card;
pub mod counts;
pub mod kernels;
mod pooled;

pub use card::{Bound, CARDS, Card, H100_PCIE, H100_SXM, OVERHEADS, Overheads, Predicted};
pub use counts::RunCounts;
pub use kernels::{HostCost, KernelCost, host_cost, kernel_costs};

use crate::model::ModelConfig;

/// A run's kernels, host traffic and predictions on one card.
#[derive(Debug, Clone)]
pub struct CostModel {
    pub card: Card,
    pub overheads: Overheads,
    pub counts: RunCounts,
    pub kernels: Vec<(KernelCost, Predicted)>,
    pub host: HostCost,
    /// Host seconds over the run.
    pub host_s: f64,
}

impl CostModel {
    pub fn new(config: &ModelConfig, embed_dim: usize, counts: RunCounts, card: Card) -> Self {
        let overheads = OVERHEADS;
        let kernels = kernel_costs(config, embed_dim, &counts)
            .into_iter()
            .map(|k| {
                let p = card::predict(&card, &overheads, &k);
                (k, p)
            })
            .collect();
        let host = host_cost(config, embed_dim, &counts);
        let host_s = card::predict_host(&card, &overheads, &host);
        Self {
            card,
            overheads,
            counts,
            kernels,
            host,
            host_s,
        }
    }

    fn per_batch(&self, seconds: f64) -> f64 {
        seconds / self.counts.batches.max(1) as f64
    }

    /// Predicted ms per batch (weights in L2, weights re-read from memory).
    pub fn ms_per_batch(&self) -> (f64, f64) {
        let best: f64 = self.kernels.iter().map(|(_, p)| p.best).sum::<f64>() + self.host_s;
        let worst: f64 = self.kernels.iter().map(|(_, p)| p.worst).sum::<f64>() + self.host_s;
        (self.per_batch(best) * 1e3, self.per_batch(worst) * 1e3)
    }

    /// Model FLOPs over the run (equal to `crate::flops::Work::flops`).
    pub fn model_flops(&self) -> u64 {
        self.kernels.iter().map(|(k, _)| k.model_flops).sum()
    }

    pub fn to_json(&self) -> serde_json::Value {
        let scenes = self.counts.scenes.max(1) as f64;
        let kernels: Vec<_> = self
            .kernels
            .iter()
            .map(|(k, p)| {
                serde_json::json!({
                    "kernel": k.kernel,
                    "dispatches_per_batch": self.per_batch(k.dispatches as f64),
                    "workgroups_per_batch": self.per_batch(k.workgroups as f64),
                    "mflops_per_scene": k.flops as f64 / scenes / 1e6,
                    "model_mflops_per_scene": k.model_flops as f64 / scenes / 1e6,
                    "mb_per_scene_l2": k.bytes_l2 as f64 / scenes / 1e6,
                    "mb_per_scene_dram": k.bytes_dram as f64 / scenes / 1e6,
                    "flop_per_byte_l2": ratio(k.flops, k.bytes_l2),
                    "flop_per_byte_dram": ratio(k.flops, k.bytes_dram),
                    "compute_ms_per_batch": self.per_batch(p.compute) * 1e3,
                    "memory_ms_per_batch_l2": self.per_batch(p.memory_l2) * 1e3,
                    "memory_ms_per_batch_dram": self.per_batch(p.memory_dram) * 1e3,
                    "workgroup_ms_per_batch": self.per_batch(p.workgroup) * 1e3,
                    "launch_ms_per_batch": self.per_batch(p.launch) * 1e3,
                    "predicted_ms_per_batch": self.per_batch(p.best) * 1e3,
                    "predicted_ms_per_batch_dram": self.per_batch(p.worst) * 1e3,
                    "bound": p.bound.to_string(),
                })
            })
            .collect();
        let (best, worst) = self.ms_per_batch();
        serde_json::json!({
            "card": self.card.key,
            "card_name": self.card.name,
            "peak_tflops_fp32": self.card.peak_flops / 1e12,
            "bandwidth_tb_per_sec": self.card.bandwidth / 1e12,
            "sms": self.card.sms,
            "bus_gb_per_sec": self.card.bus / 1e9,
            "dispatch_us": self.overheads.dispatch * 1e6,
            "submission_us": self.overheads.submission * 1e6,
            "counts": self.counts,
            "kernels": kernels,
            "submissions_per_batch": self.per_batch(self.host.submissions as f64),
            "host_mb_per_batch": self.per_batch((self.host.upload_bytes + self.host.readback_bytes) as f64) / 1e6,
            "host_ms_per_batch": self.per_batch(self.host_s) * 1e3,
            "predicted_ms_per_batch": best,
            "predicted_ms_per_batch_dram": worst,
        })
    }

    /// The per-kernel table, markdown.
    pub fn table(&self) -> String {
        let scenes = self.counts.scenes.max(1) as f64;
        let mut s = format!(
            "| kernel | dispatches / batch | MFLOP / scene (model) | MB / scene, L2 .. DRAM | FLOP / byte, L2 .. DRAM | predicted ms / batch, L2 .. DRAM ({}) | bound |\n|---|--:|--:|--:|--:|--:|---|\n",
            self.card.name
        );
        for (k, p) in &self.kernels {
            s += &format!(
                "| {} | {:.0} | {:.2} ({:.2}) | {:.3} .. {:.3} | {:.1} .. {:.1} | {:.3} .. {:.3} | {} |\n",
                k.kernel,
                self.per_batch(k.dispatches as f64),
                k.flops as f64 / scenes / 1e6,
                k.model_flops as f64 / scenes / 1e6,
                k.bytes_l2 as f64 / scenes / 1e6,
                k.bytes_dram as f64 / scenes / 1e6,
                ratio(k.flops, k.bytes_l2),
                ratio(k.flops, k.bytes_dram),
                self.per_batch(p.best) * 1e3,
                self.per_batch(p.worst) * 1e3,
                p.bound,
            );
        }
        let host_mb = (self.host.upload_bytes + self.host.readback_bytes) as f64 / scenes / 1e6;
        s += &format!(
            "| host: bus + {:.0} submissions | | | {:.3} over the bus | | {:.3} | |\n",
            self.per_batch(self.host.submissions as f64),
            host_mb,
            self.per_batch(self.host_s) * 1e3
        );
        let flops: u64 = self.kernels.iter().map(|(k, _)| k.flops).sum();
        let (best, worst) = self.ms_per_batch();
        s += &format!(
            "| total | {:.0} | {:.2} ({:.2}) | | | **{best:.3} .. {worst:.3}** | |\n",
            self.per_batch(self.kernels.iter().map(|(k, _)| k.dispatches).sum::<u64>() as f64),
            flops as f64 / scenes / 1e6,
            self.model_flops() as f64 / scenes / 1e6,
        );
        s
    }
}

fn ratio(flops: u64, bytes: u64) -> f64 {
    if bytes == 0 {
        0.0
    } else {
        flops as f64 / bytes as f64
    }
}

#[cfg(test)]
mod tests;
