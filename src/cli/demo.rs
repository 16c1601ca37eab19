//! `smartrefine demo`: the whole system on synthetic scenes in one command: backbone proposals,
//! fixed and adaptive refinement, accuracy, compute, speed, and pictures; with `--av2`, the same
//! on real Argoverse 2 scenes drawn over their maps.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use clap::Args;
use smartrefine::data::av2::Agents;
use smartrefine::data::backbone::Backbone;
use smartrefine::data::synth::{AgentCount, SynthConfig};
use smartrefine::demo::{
    AgentsDemoOptions, AgentsReport, Av2AgentsOptions, Av2DemoOptions, DemoOptions, HIGH, LOW,
    Provenance, TableStyle, provenance, render_agents_table, render_calibration, render_cohorts,
    render_curves, render_table, render_transitions, run as run_demo, run_agents, run_av2,
    run_av2_agents,
};
use smartrefine::engine::Device;
use smartrefine::schedule::{
    BudgetSplit, DEFAULT_REDUCE, DEFAULT_SPLIT, DEFAULT_STOP, ScoreReduce, StopRule,
};
use smartrefine::tensor_file::TensorFile;
use smartrefine::{Error, Result};

#[derive(Args)]
pub struct DemoArgs {
    /// Horizon preset: argo1 (2 s history, 3 s future) or av2 (5 s, 6 s).
    #[arg(long, default_value_t = SynthConfig::ARGO1)]
    config: SynthConfig,
    /// Synthetic scenes to generate and refine (default 3000, about a minute on two CPU cores;
    /// 300 with --agents).
    #[arg(long)]
    scenes: Option<usize>,
    /// Multi-agent scenes: N interacting agents per synthetic scene (or a range, 1-12), each
    /// refined; the table adds the joint metrics (worlds, collisions). With --av2 it says which
    /// agents of each real scenario: `focal` (the default) its focal track, `scored` every
    /// scored track valid at the present over the scenario's one map (a count is an error
    /// there, as `focal` or `scored` is without --av2).
    #[arg(long)]
    agents: Option<String>,
    /// Seed of the scene set.
    #[arg(long, default_value_t = 2024)]
    seed: u64,
    /// The built-in backbone: lanes (follows the lane graph) or kinematic (ignores the map).
    #[arg(long, default_value_t = Backbone::Lanes)]
    backbone: Backbone,
    /// Weight file (default: the shipped weights trained for the backbone,
    /// weights/<config>-lanes.safetensors or weights/<config>-synth.safetensors for the
    /// kinematic backbone; else weights/<config>-untrained.safetensors).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// With --agents: joint weights (docs/joint.md) whose rows and pictures follow the per-agent
    /// ones (default: the shipped weights/<config>-joint.safetensors where there is one).
    #[arg(long, conflicts_with = "no_joint")]
    joint_weights: Option<PathBuf>,
    /// With --agents: no joint rows.
    #[arg(long)]
    no_joint: bool,
    /// Compute path: cpu, gpu or auto.
    #[arg(long, default_value_t = Device::Auto)]
    device: Device,
    /// Adaptive-refinement thresholds, one table row each (comma-separated; the first is named
    /// in the scene pictures). Default: the paper's 0.5 and the quartiles of the set's initial
    /// quality scores.
    #[arg(long, value_delimiter = ',')]
    threshold: Vec<f32>,
    /// Score reductions for the adaptive rows (comma-separated: mean, max, min, top, weighted);
    /// each threshold runs with each. Default: the engine's default reduction (`refine
    /// --score-reduce`).
    #[arg(long, value_delimiter = ',', default_values_t = [DEFAULT_REDUCE])]
    score_reduce: Vec<ScoreReduce>,
    /// Stop rules for the adaptive rows (comma-separated: fall, plateau:M); each threshold and
    /// reduction runs with each. Default: the engine's default rule (`refine --stop-rule`).
    #[arg(long, value_delimiter = ',', default_values_t = [DEFAULT_STOP])]
    stop_rule: Vec<StopRule>,
    /// Compute budgets in iterations per scene (comma-separated), one table row each, run with
    /// the first threshold and reduction on batches of 128 scenes; Fig. 4's budget curve runs
    /// 1..I besides.
    #[arg(
        long,
        value_delimiter = ',',
        default_values_t = [2.0],
        allow_negative_numbers = true
    )]
    budget: Vec<f32>,
    /// How the budget runs share a budget out over the rounds: paced, even or greedy.
    #[arg(long, default_value_t = DEFAULT_SPLIT)]
    budget_split: BudgetSplit,
    /// Folder for the pictures.
    #[arg(long, default_value = "smartrefine-demo")]
    out: PathBuf,
    /// Scene pictures to draw.
    #[arg(long, default_value_t = 4)]
    pictures: usize,
    /// Run on real Argoverse 2 scenes instead: a scenario folder (scenario_<id>.parquet and
    /// log_map_archive_<id>.json) or a folder of them. Implies the av2 horizon; draws every
    /// scene; the first --threshold (default 0.5) is the adaptive run's. With --agents scored:
    /// every scored agent of each scenario, the multi-agent table (joint metrics, collisions)
    /// and one picture per scenario.
    #[arg(long)]
    av2: Option<PathBuf>,
    /// Print the tables as Markdown (for documents) instead of aligned text.
    #[arg(long)]
    markdown: bool,
}

impl DemoArgs {
    fn table_style(&self) -> TableStyle {
        if self.markdown {
            TableStyle::Markdown
        } else {
            TableStyle::Text
        }
    }
}

/// `weights/<name>` under the working directory, else under the source checkout.
fn shipped(name: &str) -> Option<PathBuf> {
    [
        Path::new("weights"),
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("weights"),
    ]
    .iter()
    .map(|dir| dir.join(name))
    .find(|p| p.is_file())
}

/// The shipped trained weights for `backbone`'s proposals (`-lanes` or, for the kinematic
/// backbone, `-synth`), else the untrained ones.
fn default_weights(config: SynthConfig, backbone: Backbone) -> PathBuf {
    let trained = match backbone {
        Backbone::Lanes => "lanes",
        Backbone::Kinematic => "synth",
    };
    shipped(&format!("{config}-{trained}.safetensors"))
        .or_else(|| shipped(&format!("{config}-untrained.safetensors")))
        .unwrap_or_else(|| PathBuf::from(format!("weights/{config}-untrained.safetensors")))
}

/// What trained weights say about their training: data, and validation minFDE against the
/// backbone's.
fn trained_note(weights: &Path, scenes: &str) -> Result<String> {
    let file = TensorFile::open(weights)?;
    let meta = file.metadata();
    let get = |key: &str| meta.get(key).map(String::as_str).unwrap_or("?");
    let number = |key: &str| meta.get(key).and_then(|v| v.parse::<f64>().ok());
    let mut note = format!(
        "\nthese weights are TRAINED on synthetic {} scenes with the {} backbone's proposals ({} \
         scenes, seed {}; validated on {} scenes, seed {})",
        get("config"),
        meta.get("backbone").map_or("kinematic", String::as_str),
        get("train_scenes"),
        get("train_seed"),
        get("val_scenes"),
        get("val_seed")
    );
    if let (Some(refined), Some(backbone)) = (
        number("val_refined_min_fde"),
        number("val_backbone_min_fde"),
    ) {
        note.push_str(&format!(
            ";\nvalidation minFDE {refined:.3} m against the backbone's {backbone:.3} m"
        ));
    }
    note.push_str(&format!(". {scenes}\n"));
    Ok(note)
}

pub fn run(args: DemoArgs) -> Result<()> {
    if let Some(dir) = args.av2.clone() {
        return match args.agents.as_deref().map(str::parse::<Agents>) {
            None | Some(Ok(Agents::Focal)) => run_av2_demo(&args, dir),
            Some(Ok(Agents::Scored)) => run_av2_agents_demo(&args, dir),
            Some(Err(_)) => Err(Error::Input(format!(
                "--av2 takes --agents focal or scored (a real scenario's agents are its own), not \
                 `{}`; a count of agents makes synthetic scenes, without --av2",
                args.agents.as_deref().unwrap_or_default()
            ))),
        };
    }
    if let Some(agents) = &args.agents {
        if agents.parse::<Agents>().is_ok() {
            return Err(Error::Input(format!(
                "--agents {agents} chooses the agents of real scenarios: add --av2 DIR (synthetic \
                 scenes take a count, --agents 8 or 1-12)"
            )));
        }
        let count: AgentCount = agents
            .parse()
            .map_err(|e| Error::Input(format!("--agents {e}")))?;
        return run_agents_demo(&args, count);
    }
    let weights = weights(&args, args.config);
    let options = DemoOptions {
        config: args.config,
        scenes: args.scenes.unwrap_or(3000),
        seed: args.seed,
        backbone: args.backbone,
        weights: weights.clone(),
        device: args.device,
        thresholds: args.threshold.clone(),
        reductions: args.score_reduce.clone(),
        stop_rules: args.stop_rule.clone(),
        budgets: args.budget.clone(),
        split: args.budget_split,
        out_dir: args.out.clone(),
        pictures: args.pictures,
        progress: std::io::stderr().is_terminal(),
    };
    let (_, provenance) = smartrefine::demo::preflight(&options)?;
    announce(
        &args,
        args.config,
        &weights,
        &format!(
            "{} synthetic {} scenes (seed {}, {} backbone)",
            options.scenes, args.config, args.seed, args.backbone
        ),
        provenance,
        "This demo's scenes come from another seed.",
    )?;
    let report = run_demo(&options)?;
    let style = args.table_style();
    println!("device: {}", report.device);
    println!(
        "scene generation (maps, driving, backbone): {:.0} scenes/s\n",
        report.synth_scenes_per_second
    );
    if report.automatic_thresholds {
        println!(
            "adaptive thresholds: 0.5 (the paper's) and the quartiles of this set's initial quality \
             scores ({}),\nso that each adaptive row skips a different share of scenes.\n",
            report.thresholds[1..]
                .iter()
                .map(|t| t.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    print!("{}", render_table(&report.rows, style));
    if let Some(g) = report.truth_smoothness {
        println!("ground truth: smoothness {g:.4} (the same measure over its valid steps)");
    }
    print_legend();
    println!(
        "budget B: at most B iterations per scene on average over each batch of 128 scenes \
         (docs/scheduling.md)."
    );
    println!(
        "\nminFDE against mean iterations (the paper's Fig. 4): minFDE (mean iterations) of each \
         run; adaptive: the run with\n--max-iterations I' (from the uncapped run and the fixed \
         runs, exactly); budget: the run with --budget B:\n"
    );
    print!("{}", render_curves(&report.curves, style));
    println!(
        "\nquality scores across iterations (the paper's Fig. 5): the scenes whose target quality \
         score before refinement\nis below {LOW} or above {HIGH}, as training defines it (d_i: \
         summed error of the best mode after i fixed iterations,\ntarget_i = (d_max - d_i) / \
         (d_max - d_min)); their best mode's predicted and target score, its mean error, and\n\
         how many each iteration improves or worsens (error change beyond 1 cm per step):\n"
    );
    print!("{}", render_cohorts(&report.cohorts, style));
    println!(
        "\ncalibration of the quality score (calibration.svg), every scene's best mode per \
         state: mean predicted and target score\nand their correlation over scenes:\n"
    );
    print!("{}", render_calibration(&report.calibration, style));
    println!(
        "\nwhat each iteration of a fixed run does: scenes by best-mode FDE, trajectories by their \
         own FDE,\nchanges beyond 1 cm; the last columns: scenes whose mean quality score fell \
         (held) at that iteration, and how many of them got worse:\n"
    );
    print!("{}", render_transitions(&report.transitions, style));
    println!("\npictures:");
    for p in &report.pictures {
        println!("  {}", p.display());
    }
    Ok(())
}

fn print_legend() {
    println!(
        "\nminADE/minFDE in metres over the best of {} modes; MR: minFDE > 2 m; brier-minFDE adds \
         (1 - p_best)^2;\nsmoothness: mean |p[t+1] - 2 p[t] + p[t-1]| (m) over every mode and \
         step, p[-1] the agent now.\nMFLOPs per scene: refinement only, counted from the real neighbour and \
         iteration counts (smartrefine::flops);\nscenes/s measured on this run (backbone alone: \
         the backbone's own speed).",
        smartrefine::data::backbone::MODES
    );
}

/// What the weights' provenance means for the numbers that follow.
fn provenance_note(
    provenance: Provenance,
    weights: &Path,
    config: SynthConfig,
    backbone: Backbone,
    scenes: &str,
) -> Result<()> {
    let trained_for = TensorFile::open(weights)?
        .metadata()
        .get("backbone")
        .cloned()
        .unwrap_or_else(|| "kinematic".into());
    if provenance == Provenance::Trained && trained_for != backbone.name() {
        println!(
            "\nNOTE: these weights were trained behind the {trained_for} backbone, the scenes \
             here come from the {backbone} backbone: refinement sees proposals unlike those it \
             learnt from."
        );
    }
    match provenance {
        Provenance::Untrained => println!(
            "\nNOTE: these weights are UNTRAINED (initialised as the official code initialises \
             the model, never trained).\nRefinement with them does not improve accuracy, and \
             their quality scores carry no information:\nthe table shows the machinery \
             (schedules, iteration counts, compute, speed), not the method's benefit.\n\
             Trained weights go in weights/{config}-{}.safetensors; the demo uses them when \
             present.\n",
            if backbone == Backbone::Lanes {
                "lanes"
            } else {
                "synth"
            }
        ),
        Provenance::Unknown => println!(
            "\nNOTE: {} does not say whether it was trained (no `trained` metadata); read the \
             numbers accordingly.\n",
            weights.display()
        ),
        Provenance::Trained => println!("{}", trained_note(weights, scenes)?),
    }
    Ok(())
}

/// `weights/...` for `config`: `--weights`, else the shipped default for the backbone.
fn weights(args: &DemoArgs, config: SynthConfig) -> PathBuf {
    args.weights
        .clone()
        .unwrap_or_else(|| default_weights(config, args.backbone))
}

/// The joint weights of a multi-agent run for `config`: `--joint-weights`, else the shipped
/// ones where they exist; none with `--no-joint`.
fn joint_weights(args: &DemoArgs, config: SynthConfig) -> Option<PathBuf> {
    if args.no_joint {
        return None;
    }
    args.joint_weights
        .clone()
        .or_else(|| shipped(&format!("{config}-joint.safetensors")))
}

/// The demo's first line (`what` it runs, then the weights) and what the weights' provenance
/// means for the numbers that follow (`scenes`: where this run's scenes come from).
fn announce(
    args: &DemoArgs,
    config: SynthConfig,
    weights: &Path,
    what: &str,
    provenance: Provenance,
    scenes: &str,
) -> Result<()> {
    println!("smartrefine demo: {what}, weights {}", weights.display());
    provenance_note(provenance, weights, config, args.backbone, scenes)
}

/// `demo --agents N`: multi-agent synthetic scenes, per-agent and joint metrics, pictures.
fn run_agents_demo(args: &DemoArgs, agents: AgentCount) -> Result<()> {
    let weights = weights(args, args.config);
    let options = AgentsDemoOptions {
        config: args.config,
        scenes: args.scenes.unwrap_or(300),
        seed: args.seed,
        agents,
        backbone: args.backbone,
        weights: weights.clone(),
        joint_weights: joint_weights(args, args.config),
        device: args.device,
        out_dir: args.out.clone(),
        pictures: args.pictures,
    };
    announce(
        args,
        args.config,
        &weights,
        &format!(
            "{} synthetic {} scenes of {agents} interacting agents (seed {}, {} backbone)",
            options.scenes, args.config, args.seed, args.backbone
        ),
        provenance(&weights)?,
        "This demo's scenes come from another seed.",
    )?;
    if let Some(joint) = &options.joint_weights {
        println!("joint rows: weights {} (docs/joint.md)", joint.display());
    }
    let report = run_agents(&options)?;
    print_agents_report(&report, args.table_style());
    Ok(())
}

/// The multi-agent table, its legend and the pictures.
fn print_agents_report(report: &AgentsReport, style: TableStyle) {
    println!("device: {}", report.device);
    println!(
        "{} scenes, {} agents; every agent refined with the model as it is (its own quality \
         score decides for it)\n",
        report.scenes, report.agents
    );
    print!("{}", render_agents_table(report, style));
    println!(
        "\nminADE, minFDE, MR: per agent, averaged over agents. avgMinADE, avgMinFDE, actorMR: \
         over each scene's K worlds\n(world k = every agent's mode k; the best world by mean FDE), \
         as the Argoverse 2 multi-agent track scores them.\ncollisions: the share of agents \
         that come within 1 m of another agent of the best world at the same step.\n"
    );
    for p in &report.pictures {
        println!("wrote {}", p.display());
    }
}

/// `demo --av2 DIR --agents scored`: every scored agent of real scenarios, one picture each.
fn run_av2_agents_demo(args: &DemoArgs, input: PathBuf) -> Result<()> {
    let config = SynthConfig::AV2;
    let weights = weights(args, config);
    announce(
        args,
        config,
        &weights,
        &format!(
            "every scored agent of the Argoverse 2 scenarios in {} ({} backbone)",
            input.display(),
            args.backbone
        ),
        provenance(&weights)?,
        "The scenes below are real Argoverse 2 scenes.",
    )?;
    let joint = joint_weights(args, config);
    if let Some(joint) = &joint {
        println!("joint rows: weights {} (docs/joint.md)", joint.display());
    }
    let run = run_av2_agents(&Av2AgentsOptions {
        input,
        backbone: args.backbone,
        weights: weights.clone(),
        joint_weights: joint,
        device: args.device,
        out_dir: args.out.clone(),
    })?;
    for (_, reason) in &run.skipped {
        eprintln!("skipped: {reason}");
    }
    println!(
        "{:<36}  {:<10}  {:>6}  {:>6}  {:>8}  {:>5}  {:>8}  agents",
        "scenario", "city", "scored", "future", "left out", "lanes", "points"
    );
    for s in &run.scenes {
        let mut types: Vec<(String, usize)> = Vec::new();
        for t in &s.object_types {
            match types.iter_mut().find(|(name, _)| name == t) {
                Some((_, n)) => *n += 1,
                None => types.push((t.clone(), 1)),
            }
        }
        let types: Vec<String> = types.iter().map(|(t, n)| format!("{n} {t}")).collect();
        println!(
            "{:<36}  {:<10}  {:>6}  {:>6}  {:>8}  {:>5}  {:>8}  {}",
            s.scenario_id,
            s.city,
            s.object_types.len(),
            s.with_future,
            s.left_out,
            s.lane_segments,
            s.lane_points,
            types.join(", ")
        );
    }
    println!(
        "\nscored: the focal track and every scored track valid at step 49, each refined as an \
         agent of its scenario;\nfuture: those with a future in the file (only they are scored); \
         left out: scored tracks without step 49;\nlanes, points: the lane segments within 150 m \
         of any agent and their centerline points, stored once per scene.\n"
    );
    print_agents_report(&run.report, args.table_style());
    if !run.skipped.is_empty() {
        println!(
            "\n{} scenario folder(s) skipped (reasons on standard error)",
            run.skipped.len()
        );
    }
    Ok(())
}

/// `demo --av2 DIR`: real scenes, one picture each.
fn run_av2_demo(args: &DemoArgs, input: PathBuf) -> Result<()> {
    let config = SynthConfig::AV2;
    let weights = weights(args, config);
    let options = Av2DemoOptions {
        input: input.clone(),
        backbone: args.backbone,
        weights: weights.clone(),
        device: args.device,
        threshold: args.threshold.first().copied().unwrap_or(0.5),
        out_dir: args.out.clone(),
    };
    announce(
        args,
        config,
        &weights,
        &format!(
            "Argoverse 2 scenes from {} ({} backbone)",
            input.display(),
            args.backbone
        ),
        provenance(&weights)?,
        "The scenes below are real Argoverse 2 scenes.",
    )?;
    let report = run_av2(&options)?;
    for (_, reason) in &report.skipped {
        eprintln!("skipped: {reason}");
    }
    println!("device: {}\n", report.device);
    println!(
        "{:<36}  {:<10}  {:<18}  {:>5}  {:>8}  {:>9}  {:>9}  {:>9}  {:>5}",
        "scenario",
        "city",
        "focal track",
        "lanes",
        "points",
        "FDE prop",
        "FDE fixed",
        "FDE adapt",
        "iters"
    );
    for s in &report.scenes {
        let fde = |i: usize| s.fde.map_or("-".to_string(), |f| format!("{:.2}", f[i]));
        println!(
            "{:<36}  {:<10}  {:<18}  {:>5}  {:>8}  {:>9}  {:>9}  {:>9}  {:>5}",
            s.scenario_id,
            s.city,
            format!("{} {}", s.object_type, s.track_id),
            s.lane_segments,
            s.lane_points,
            fde(0),
            fde(1),
            fde(2),
            s.adaptive_iterations
        );
    }
    println!(
        "\nlanes: lane segments within 150 m of the focal agent; points: their centerline points;\n\
         FDE: best-mode final displacement (m) of the backbone's proposals, after {} fixed \
         iterations and adaptively (threshold {}); \"-\": no future in the file, nothing to \
         score;\niters: iterations the adaptive run spent.",
        report.iterations, report.threshold
    );
    if report.rows.is_empty() {
        println!("\nno scene has a future in its file: there is no ground truth to score against.");
    } else {
        println!();
        print!("{}", render_table(&report.rows, args.table_style()));
        print_legend();
    }
    println!("\npictures:");
    for s in &report.scenes {
        println!("  {}", s.picture.display());
    }
    if !report.skipped.is_empty() {
        println!(
            "\n{} scenario folder(s) skipped (reasons on standard error)",
            report.skipped.len()
        );
    }
    Ok(())
}
