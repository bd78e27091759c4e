//! Bearer tokens: random, recognisable by prefix, stored only as a SHA-256 hash.

use sha2::{Digest, Sha256};

use crate::ids::random_text;
use crate::storage::rfc3339_ms;
use crate::storage::{NewToken, Role, Store, TokenRecord};

/// Every token starts with this, so a leaked one is easy to find in a scan of code or logs.
pub const TOKEN_PREFIX: &str = "xrcal_";

/// Random characters per token: 32 of 62 symbols is about 190 bits.
const TOKEN_RANDOM_CHARS: usize = 32;

/// Who is calling, once the token checked out.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Principal {
    /// The token's id (not the secret).
    pub token_id: String,
    /// What it may do.
    pub role: Role,
    /// The vehicle a `vehicle` token is bound to.
    pub vehicle_id: Option<String>,
    /// A human-readable name (for claims: who holds the job).
    pub name: String,
}

impl Principal {
    fn from_record(record: TokenRecord) -> Self {
        let name = record
            .name
            .clone()
            .unwrap_or_else(|| format!("{} {}", record.role.as_str(), short_id(&record.token_id)));
        Self {
            token_id: record.token_id,
            role: record.role,
            vehicle_id: record.vehicle_id,
            name,
        }
    }
}

fn short_id(id: &str) -> &str {
    &id[..id.len().min(8)]
}

/// SHA-256 of a token, hex: the only form a token is stored in.
pub fn hash_token(token: &str) -> String {
    let digest = Sha256::digest(token.as_bytes());
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// A newly made token: the secret (shown once) and what is stored.
#[derive(Debug)]
pub struct IssuedToken {
    /// The bearer secret; never stored, never logged.
    pub secret: String,
    /// The stored id.
    pub token_id: String,
}

/// Makes and stores a token, valid until `expires_at_ms` (`None`: until revoked).
pub async fn issue_token(
    store: &Store,
    role: Role,
    vehicle_id: Option<String>,
    name: Option<String>,
    expires_at_ms: Option<i64>,
    now_ms: i64,
) -> anyhow::Result<IssuedToken> {
    if expires_at_ms.is_some_and(|at| at <= now_ms) {
        anyhow::bail!("the token would expire before it is made; give a positive --expires-in");
    }
    if role == Role::Vehicle && vehicle_id.as_deref().is_none_or(str::is_empty) {
        anyhow::bail!("a vehicle token needs --vehicle ID");
    }
    if role != Role::Vehicle && vehicle_id.is_some() {
        anyhow::bail!("only vehicle tokens are bound to a vehicle; drop --vehicle");
    }
    let secret = format!(
        "{TOKEN_PREFIX}{}_{}",
        role.as_str(),
        random_text(TOKEN_RANDOM_CHARS)?
    );
    let token_id = crate::ids::new_id(crate::ids::IdKind::Token)?;
    store
        .create_token(&NewToken {
            token_id: token_id.clone(),
            token_hash: hash_token(&secret),
            role,
            vehicle_id,
            name,
            created_at_ms: now_ms,
            expires_at_ms,
        })
        .await?;
    Ok(IssuedToken { secret, token_id })
}

/// Why a bearer secret does not let its caller in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Not a token of this server.
    Unknown,
    /// Past its expiry.
    Expired {
        /// When it expired.
        at_ms: i64,
    },
    /// Revoked by an administrator.
    Revoked {
        /// When.
        at_ms: i64,
    },
}

impl Refusal {
    /// What the caller is told (the secret itself is never repeated).
    pub fn message(self) -> String {
        let new_one = "ask an administrator for a new one (`xrcal admin create-token`)";
        match self {
            Refusal::Unknown => "send a valid token as 'Authorization: Bearer <token>' (make one \
                                 with `xrcal admin create-token`)"
                .to_owned(),
            Refusal::Expired { at_ms } => {
                format!("this token expired at {}; {new_one}", rfc3339_ms(at_ms))
            }
            Refusal::Revoked { at_ms } => {
                format!("this token was revoked at {}; {new_one}", rfc3339_ms(at_ms))
            }
        }
    }
}

/// Whether a stored token works at `now_ms`.
pub fn check_live(record: &TokenRecord, now_ms: i64) -> Result<(), Refusal> {
    if let Some(at_ms) = record.revoked_at_ms {
        return Err(Refusal::Revoked { at_ms });
    }
    match record.expires_at_ms {
        Some(at_ms) if at_ms <= now_ms => Err(Refusal::Expired { at_ms }),
        _ => Ok(()),
    }
}

/// Looks a bearer secret up and checks it still works at `now_ms`.
pub async fn authenticate(
    store: &Store,
    secret: &str,
    now_ms: i64,
) -> anyhow::Result<Result<Principal, Refusal>> {
    if !secret.starts_with(TOKEN_PREFIX) || secret.len() > 200 {
        return Ok(Err(Refusal::Unknown));
    }
    let Some(record) = store.find_token(&hash_token(secret)).await? else {
        return Ok(Err(Refusal::Unknown));
    };
    Ok(check_live(&record, now_ms).map(|()| Principal::from_record(record)))
}

/// Whether the token of an open connection (a session) still works at `now_ms`: revoking or
/// expiring a token ends what it holds open, not only its next request.
pub async fn still_valid(
    store: &Store,
    token_id: &str,
    now_ms: i64,
) -> anyhow::Result<Result<(), Refusal>> {
    Ok(match store.get_token(token_id).await? {
        Some(record) => check_live(&record, now_ms),
        None => Err(Refusal::Unknown),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(expires_at_ms: Option<i64>, revoked_at_ms: Option<i64>) -> TokenRecord {
        TokenRecord {
            token_id: "tok_1".into(),
            role: Role::Staff,
            vehicle_id: None,
            name: None,
            created_at_ms: 0,
            expires_at_ms,
            revoked_at_ms,
        }
    }

    #[test]
    fn expiry_and_revocation_end_a_token() {
        assert_eq!(check_live(&record(None, None), 5), Ok(()));
        assert_eq!(check_live(&record(Some(10), None), 9), Ok(()));
        assert_eq!(
            check_live(&record(Some(10), None), 10),
            Err(Refusal::Expired { at_ms: 10 }),
            "it ends at its expiry"
        );
        assert_eq!(
            check_live(&record(Some(10), Some(3)), 5),
            Err(Refusal::Revoked { at_ms: 3 }),
            "revocation wins"
        );
        let message = Refusal::Revoked { at_ms: 0 }.message();
        assert!(
            message.contains("revoked at 1970-01-01T00:00:00.000Z"),
            "{message}"
        );
    }

    #[test]
    fn token_hashes_are_stable() {
        assert_eq!(hash_token("xrcal_staff_x"), hash_token("xrcal_staff_x"));
        assert_eq!(
            hash_token("abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
