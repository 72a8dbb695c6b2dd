//! `planloc`: the one binary. Each subcommand is a thin wrapper over a library crate: it parses
//! flags and calls the library (`*_cmd.rs`, one file a subcommand; start at [`Command`]).

mod config_cmd;
mod eval_cmd;
mod heap;
mod localise_cmd;
mod node_cmd;
mod pseudolabel_cmd;
mod router_cmd;
mod sim_cmd;
mod train_cmd;
mod viewer;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

// Counts live heap bytes for the memory figures of long runs (`planloc localise --json`).
#[global_allocator]
static ALLOCATOR: heap::CountingAllocator = heap::CountingAllocator;

/// Robots that localise in building floorplans and improve their own perception while they work.
#[derive(Debug, Parser)]
#[command(name = "planloc", version, about, long_about = None, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The whole system on this machine: two buildings, a cloud and two robots over Zenoh on
    /// loopback, learning between two missions; prints error and mIoU before and after.
    Demo(planloc_experiments::demo::DemoArgs),
    /// Learning while the robot drives: one long mission with the cloud in online mode, each
    /// version the robot ran scored on a second drive (mIoU and x-y error against time).
    Online(planloc_experiments::online::OnlineArgs),
    /// The paper's claims (its Tables 1, 3 and 6 and the loop over rounds) over seeds, in
    /// buildings at the paper's realism and harder: writes report.md with tables and plots.
    Paper(planloc_experiments::paper::PaperArgs),
    /// Check configuration files, print the defaults, or name a floorplan.
    #[command(subcommand)]
    Config(config_cmd::ConfigCommand),
    /// Generate a synthetic building and record robot drives through it (ROS 2 MCAP bags).
    Sim(sim_cmd::SimArgs),
    /// Localise a recording in a floorplan (point-to-plane ICP) and report the error.
    Localise(localise_cmd::LocaliseArgs),
    /// Make self-supervised pseudolabels for a recording from its localised scans and the floorplan.
    Pseudolabel(pseudolabel_cmd::PseudolabelArgs),
    /// Train the segmentation network on labelled images (pretraining, or adapting with --init).
    Train(train_cmd::TrainArgs),
    /// Score weights on labelled images: mIoU over the whole image and inside the field of view.
    Eval(eval_cmd::EvalArgs),
    /// Run a robot node: missions from bags, pseudolabels to the cloud, model updates back.
    Edge(node_cmd::EdgeArgs),
    /// Run the cloud node: ingest, continual learning per floorplan, signed model roll-out.
    Cloud(node_cmd::CloudArgs),
    /// Run a Zenoh router that robots and the cloud connect to across machines.
    Router(router_cmd::RouterArgs),
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(err) => return usage_error(err),
    };
    init_logging();
    planloc_model::retain_freed_memory();
    let result = match cli.command {
        Command::Demo(args) => planloc_experiments::demo::run(args),
        Command::Online(args) => planloc_experiments::online::run(args),
        Command::Paper(args) => planloc_experiments::paper::run(args),
        Command::Config(command) => config_cmd::run(command),
        Command::Sim(args) => sim_cmd::run(args),
        Command::Localise(args) => localise_cmd::run(args),
        Command::Pseudolabel(args) => pseudolabel_cmd::run(args),
        Command::Train(args) => train_cmd::run(args),
        Command::Eval(args) => eval_cmd::run(args),
        Command::Edge(args) => node_cmd::run_edge(args),
        Command::Cloud(args) => node_cmd::run_cloud(args),
        Command::Router(args) => router_cmd::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {}", one_line(&err));
            ExitCode::from(1)
        }
    }
}

/// The error and its causes, outermost first, on one line; a cause that its outer message already
/// ends with (a library error that prints its source) is not said twice.
fn one_line(err: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in err.chain() {
        let text = cause.to_string();
        if line.ends_with(&text) {
            continue;
        }
        if !line.is_empty() {
            line += ": ";
        }
        line += &text;
    }
    line
}

/// `--help` and `--version` print in full; bad usage prints one line and exits 2.
fn usage_error(err: clap::Error) -> ExitCode {
    use clap::error::ErrorKind;
    match err.kind() {
        ErrorKind::DisplayHelp | ErrorKind::DisplayVersion | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
            let _ = err.print();
            if err.kind() == ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand {
                ExitCode::from(2)
            } else {
                ExitCode::SUCCESS
            }
        }
        _ => {
            // clap's message may continue on indented lines (e.g. the missing arguments);
            // keep those, drop the usage and tips, and print it all on one line.
            let rendered = err.render().to_string();
            let message: Vec<&str> = rendered
                .lines()
                .take_while(|line| !line.starts_with("Usage:") && !line.starts_with("For more information"))
                .map(str::trim)
                .filter(|line| !line.is_empty() && !line.starts_with("tip:"))
                .collect();
            eprintln!("{} (see `planloc --help`)", message.join(" "));
            ExitCode::from(2)
        }
    }
}

/// Logs go to stderr; `RUST_LOG` picks the level (default `info`, Zenoh's own at `warn`).
fn init_logging() {
    use std::io::IsTerminal;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        // Zenoh says at info what only matters when debugging the network (ids, endpoints), and
        // warns at every peer's start that gossip is off, which planloc's config does on purpose.
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn,zenoh::net::routing::hat::peer=error"));
    // Colour only on a terminal: in a file or a pipe the escape codes are noise. NO_COLOR too.
    let colour = std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none_or(|v| v.is_empty());
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_ansi(colour)
        .init();
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;
    use clap::error::ErrorKind;

    /// Every `planloc ...` example in a `--help` text, at every level of subcommand.
    fn help_examples(command: &mut clap::Command, found: &mut Vec<(String, String)>) {
        let name = command.get_name().to_owned();
        let help = command.render_long_help().to_string();
        for (i, piece) in help.split('`').enumerate() {
            // Odd pieces are inside backticks.
            if i % 2 == 1 && piece.starts_with("planloc ") {
                found.push((name.clone(), piece.to_owned()));
            }
        }
        for sub in command.get_subcommands_mut() {
            help_examples(sub, found);
        }
    }

    #[test]
    fn every_example_in_the_help_texts_names_real_subcommands_flags_and_values() {
        let mut examples = Vec::new();
        help_examples(&mut Cli::command(), &mut examples);
        assert!(examples.len() >= 10, "too few examples found: {examples:?}");
        for (help_of, example) in &examples {
            // Placeholders in capitals stand for a value: a number where a number is expected.
            let words: Vec<&str> = example
                .split_whitespace()
                .map(|w| match w {
                    "N" | "K" => "1",
                    w if w.chars().all(|c| c.is_ascii_uppercase() || c == '.' || c == '_') => "x",
                    w => w,
                })
                .collect();
            // An example may show a flag without the rest of its command (`planloc edge --config`):
            // required arguments and the last flag's value may be missing, but every subcommand,
            // flag and value shown must be real.
            let mut words = words;
            if words.last().is_some_and(|w| w.starts_with("--"))
                && Cli::try_parse_from(&words).is_err_and(|e| e.kind() == ErrorKind::InvalidValue)
            {
                // The flag exists (it asks for its value); check the rest.
                words.pop();
            }
            match Cli::try_parse_from(&words) {
                Ok(_) => {}
                Err(e) if matches!(e.kind(), ErrorKind::MissingRequiredArgument | ErrorKind::DisplayHelp) => {}
                Err(e) if e.kind() == ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {}
                Err(e) => panic!("the help of `{help_of}` shows `{example}`, which does not parse: {e}"),
            }
        }
    }
}
