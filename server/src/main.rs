use clap::Parser;

fn main() -> std::process::ExitCode {
    let args = xrcal_server::cli::Cli::parse();
    xrcal_server::cli::run(args)
}
