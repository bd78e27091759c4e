//! Bearer tokens: random, recognisable by prefix, stored only as a SHA-256 hash.

use sha2::{Digest, Sha256};

use crate::storage::{NewToken, Role, Store, TokenRecord};

/// Every token starts with this, so a leaked one is easy to find in a scan of code or logs.
pub const TOKEN_PREFIX: &str = "xrcal_";

const ALPHABET: &[u8] = b"0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz";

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

/// Random alphanumeric text from the operating system's generator.
pub fn random_text(len: usize) -> anyhow::Result<String> {
    let mut bytes = vec![0u8; len * 2];
    getrandom::fill(&mut bytes)
        .map_err(|e| anyhow::anyhow!("the system random generator failed: {e}"))?;
    // Rejection sampling keeps every symbol equally likely.
    let limit = 256 - 256 % ALPHABET.len();
    let mut text = String::with_capacity(len);
    let mut source: Vec<u8> = bytes;
    let mut next = 0;
    while text.len() < len {
        if next == source.len() {
            source = vec![0u8; 64];
            getrandom::fill(&mut source)
                .map_err(|e| anyhow::anyhow!("the system random generator failed: {e}"))?;
            next = 0;
        }
        let byte = source[next];
        next += 1;
        if usize::from(byte) < limit {
            text.push(char::from(ALPHABET[usize::from(byte) % ALPHABET.len()]));
        }
    }
    Ok(text)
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
    let token_id = format!("tok_{}", random_text(16)?);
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
    fn tokens_are_random_and_hashes_stable() {
        let a = random_text(32).unwrap();
        let b = random_text(32).unwrap();
        assert_eq!(a.len(), 32);
        assert_ne!(a, b);
        assert!(a.bytes().all(|c| c.is_ascii_alphanumeric()));
        assert_eq!(hash_token("xrcal_staff_x"), hash_token("xrcal_staff_x"));
        assert_eq!(
            hash_token("abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
