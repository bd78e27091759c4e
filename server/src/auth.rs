//! Bearer tokens: random, recognisable by prefix, stored only as a SHA-256 hash.

use sha2::{Digest, Sha256};

use crate::ids::random_text;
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

/// Makes and stores a token.
pub async fn issue_token(
    store: &Store,
    role: Role,
    vehicle_id: Option<String>,
    name: Option<String>,
    now_ms: i64,
) -> anyhow::Result<IssuedToken> {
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
        })
        .await?;
    Ok(IssuedToken { secret, token_id })
}

/// Looks a bearer secret up; `None` for unknown tokens.
pub async fn authenticate(store: &Store, secret: &str) -> anyhow::Result<Option<Principal>> {
    if !secret.starts_with(TOKEN_PREFIX) || secret.len() > 200 {
        return Ok(None);
    }
    Ok(store
        .find_token(&hash_token(secret))
        .await?
        .map(Principal::from_record))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn token_hashes_are_stable() {
        assert_eq!(hash_token("xrcal_staff_x"), hash_token("xrcal_staff_x"));
        assert_eq!(
            hash_token("abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
