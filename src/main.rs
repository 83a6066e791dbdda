use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = isomill::cli::Cli::parse();
    isomill::cli::init_tracing(cli.verbose);
    match isomill::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        // The reader of stdout went away (`isomill jobs | head -1`): nothing more to say.
        Err(e) if isomill::cli::is_broken_pipe(&e) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", isomill::cli::error_message(&e));
            std::process::ExitCode::FAILURE
        }
    }
}
