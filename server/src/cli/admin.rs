//! `xrcal admin create-token --role ROLE [--vehicle ID] [--name NAME] [--database URL]`.

use clap::Subcommand;

use super::Failure;
use crate::clock::now_ms;
use crate::config::DEFAULT_DATABASE_URL;
use crate::storage::{Role, Store};

#[derive(Debug, clap::Args)]
pub(crate) struct AdminArgs {
    #[command(subcommand)]
    command: AdminCommand,
}

#[derive(Debug, Subcommand)]
enum AdminCommand {
    /// Makes a token and prints it once (only its hash is stored).
    CreateToken {
        /// vehicle, staff, operator or admin.
        #[arg(long)]
        role: String,
        /// The vehicle a vehicle token is bound to.
        #[arg(long)]
        vehicle: Option<String>,
        /// Who holds it (shown to others, e.g. on a claimed job).
        #[arg(long)]
        name: Option<String>,
        /// sqlite://PATH or postgres://… (default: XRCAL_DATABASE_URL or sqlite://xrcal-data/xrcal.db).
        #[arg(long)]
        database: Option<String>,
    },
}

pub(crate) fn run(args: &AdminArgs) -> Result<(), Failure> {
    let AdminCommand::CreateToken {
        role,
        vehicle,
        name,
        database,
    } = &args.command;
    let role = Role::parse(role).ok_or_else(|| {
        Failure::usage(format!(
            "unknown role '{role}': use vehicle, staff, operator or admin"
        ))
    })?;
    let url = database
        .clone()
        .or_else(|| std::env::var("XRCAL_DATABASE_URL").ok())
        .unwrap_or_else(|| DEFAULT_DATABASE_URL.to_owned());
    let runtime =
        tokio::runtime::Runtime::new().map_err(|e| Failure::internal(&e.into(), false))?;
    let token = runtime
        .block_on(async {
            let store = Store::connect(&url).await?;
            crate::auth::issue_token(&store, role, vehicle.clone(), name.clone(), now_ms()).await
        })
        .map_err(|e| Failure::internal(&e, false))?;
    println!("{}", token.secret);
    Ok(())
}
