//! `xrcal admin create-token | list-tokens | revoke-token` on the database itself.

use clap::Subcommand;

use super::Failure;
use crate::auth::{Refusal, check_live};
use crate::clock::now_ms;
use crate::config::DEFAULT_DATABASE_URL;
use crate::storage::{Role, Store, TokenRecord, rfc3339_ms};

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
        /// It stops working after this long: `90s`, `15m`, `12h`, `30d` (default: never, until
        /// revoked).
        #[arg(long, value_parser = parse_duration_secs)]
        expires_in: Option<u64>,
        #[command(flatten)]
        database: DatabaseArg,
    },
    /// Lists every token: id, role, vehicle, name, when made, expiry, state (never secrets).
    ListTokens {
        /// One JSON array instead of a table.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        database: DatabaseArg,
    },
    /// Revokes a token by its id (from `list-tokens`): every request with it is refused from
    /// now on, and its open sessions end within seconds.
    RevokeToken {
        /// The token's id, `tok_…`.
        token_id: String,
        #[command(flatten)]
        database: DatabaseArg,
    },
}

#[derive(Debug, clap::Args)]
struct DatabaseArg {
    /// sqlite://PATH or postgres://… (default: XRCAL_DATABASE_URL or sqlite://xrcal-data/xrcal.db).
    #[arg(long)]
    database: Option<String>,
}

impl DatabaseArg {
    fn url(&self) -> String {
        self.database
            .clone()
            .or_else(|| std::env::var("XRCAL_DATABASE_URL").ok())
            .unwrap_or_else(|| DEFAULT_DATABASE_URL.to_owned())
    }
}

/// `90s`, `15m`, `12h`, `30d`, or plain seconds.
fn parse_duration_secs(text: &str) -> Result<u64, String> {
    let text = text.trim();
    let (number, unit_secs) = match text.char_indices().last() {
        Some((i, 's')) => (&text[..i], 1),
        Some((i, 'm')) => (&text[..i], 60),
        Some((i, 'h')) => (&text[..i], 3600),
        Some((i, 'd')) => (&text[..i], 86_400),
        _ => (text, 1),
    };
    let value: u64 = number
        .parse()
        .map_err(|_| format!("'{text}' is not a duration like 90s, 15m, 12h or 30d"))?;
    match value.checked_mul(unit_secs) {
        Some(secs) if secs > 0 => Ok(secs),
        _ => Err(format!(
            "'{text}' must be a positive duration of at most {} s",
            u64::MAX
        )),
    }
}

pub(crate) fn run(args: &AdminArgs) -> Result<(), Failure> {
    let runtime =
        tokio::runtime::Runtime::new().map_err(|e| Failure::internal(&e.into(), false))?;
    runtime.block_on(run_command(&args.command))
}

async fn run_command(command: &AdminCommand) -> Result<(), Failure> {
    let connect = |database: &DatabaseArg| {
        let url = database.url();
        async move {
            Store::connect(&url)
                .await
                .map_err(|e| Failure::internal(&e, false))
        }
    };
    match command {
        AdminCommand::CreateToken {
            role,
            vehicle,
            name,
            expires_in,
            database,
        } => {
            let role = Role::parse(role).ok_or_else(|| {
                Failure::usage(format!(
                    "unknown role '{role}': use vehicle, staff, operator or admin"
                ))
            })?;
            let store = connect(database).await?;
            let now = now_ms();
            let expires_at_ms = expires_in
                .map(|secs| i64::try_from(secs.saturating_mul(1000)).unwrap_or(i64::MAX))
                .map(|ms| now.saturating_add(ms));
            let token = crate::auth::issue_token(
                &store,
                role,
                vehicle.clone(),
                name.clone(),
                expires_at_ms,
                now,
            )
            .await
            .map_err(|e| Failure::usage(format!("{e:#}")))?;
            println!("{}", token.secret);
            let until = expires_at_ms.map_or_else(
                || "until revoked".to_owned(),
                |at| format!("until {}", rfc3339_ms(at)),
            );
            eprintln!(
                "token id {} ({until}); revoke it with `xrcal admin revoke-token {}`",
                token.token_id, token.token_id
            );
            Ok(())
        }
        AdminCommand::ListTokens { json, database } => {
            let store = connect(database).await?;
            let tokens = store
                .list_tokens()
                .await
                .map_err(|e| Failure::internal(&e, false))?;
            let now = now_ms();
            if *json {
                let rows: Vec<serde_json::Value> =
                    tokens.iter().map(|t| token_json(t, now)).collect();
                println!("{}", serde_json::Value::Array(rows));
            } else {
                for t in &tokens {
                    println!("{}", token_line(t, now));
                }
            }
            Ok(())
        }
        AdminCommand::RevokeToken { token_id, database } => {
            let store = connect(database).await?;
            let now = now_ms();
            let revoked = store
                .revoke_token(token_id, now)
                .await
                .map_err(|e| Failure::internal(&e, false))?;
            if revoked {
                println!("revoked {token_id} at {}", rfc3339_ms(now));
                return Ok(());
            }
            let known = store
                .get_token(token_id)
                .await
                .map_err(|e| Failure::internal(&e, false))?;
            Err(match known.and_then(|t| t.revoked_at_ms) {
                Some(at) => Failure::refused(format!(
                    "{token_id} was revoked already, at {}",
                    rfc3339_ms(at)
                )),
                None => Failure::not_found(format!(
                    "no token {token_id}; `xrcal admin list-tokens` lists them"
                )),
            })
        }
    }
}

fn state_name(t: &TokenRecord, now_ms: i64) -> &'static str {
    match check_live(t, now_ms) {
        Ok(()) => "active",
        Err(Refusal::Expired { .. }) => "expired",
        Err(Refusal::Revoked { .. }) => "revoked",
        Err(Refusal::Unknown) => "unknown",
    }
}

fn token_json(t: &TokenRecord, now_ms: i64) -> serde_json::Value {
    serde_json::json!({
        "token_id": t.token_id,
        "role": t.role.as_str(),
        "vehicle_id": t.vehicle_id,
        "name": t.name,
        "created_at": rfc3339_ms(t.created_at_ms),
        "expires_at": t.expires_at_ms.map(rfc3339_ms),
        "revoked_at": t.revoked_at_ms.map(rfc3339_ms),
        "state": state_name(t, now_ms),
    })
}

fn token_line(t: &TokenRecord, now_ms: i64) -> String {
    format!(
        "{}  {:8}  {:7}  vehicle {}  name {}  created {}  expires {}",
        t.token_id,
        t.role.as_str(),
        state_name(t, now_ms),
        t.vehicle_id.as_deref().unwrap_or("-"),
        t.name.as_deref().unwrap_or("-"),
        rfc3339_ms(t.created_at_ms),
        t.expires_at_ms
            .map_or_else(|| "never".to_owned(), rfc3339_ms),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_read_with_their_units() {
        assert_eq!(parse_duration_secs("90s"), Ok(90));
        assert_eq!(parse_duration_secs("15m"), Ok(900));
        assert_eq!(parse_duration_secs("12h"), Ok(43_200));
        assert_eq!(parse_duration_secs("30d"), Ok(2_592_000));
        assert_eq!(parse_duration_secs("120"), Ok(120));
        for bad in ["", "0s", "-5m", "1.5h", "12w", "99999999999999999999d"] {
            assert!(parse_duration_secs(bad).is_err(), "{bad}");
        }
    }
}
