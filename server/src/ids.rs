//! Identifiers: random text from the operating system's generator, and the id of each kind of
//! object with its recognisable prefix.

const ALPHABET: &[u8] = b"0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz";

/// What an id names; its prefix says so in logs and URLs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IdKind {
    /// `scan_…`: an uploaded scan.
    Scan,
    /// `job_…`: a calibration job (one camera of a scan).
    Job,
    /// `ref_…`: a refinement request.
    Refinement,
    /// `tok_…`: a stored token (not its secret).
    Token,
}

impl IdKind {
    fn prefix_and_len(self) -> (&'static str, usize) {
        match self {
            IdKind::Scan => ("scan_", 20),
            IdKind::Job => ("job_", 20),
            IdKind::Refinement => ("ref_", 20),
            IdKind::Token => ("tok_", 16),
        }
    }
}

/// A new random id of that kind.
pub fn new_id(kind: IdKind) -> anyhow::Result<String> {
    let (prefix, len) = kind.prefix_and_len();
    Ok(format!("{prefix}{}", random_text(len)?))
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_random_alphanumeric() {
        let a = random_text(32).unwrap();
        let b = random_text(32).unwrap();
        assert_eq!(a.len(), 32);
        assert_ne!(a, b);
        assert!(a.bytes().all(|c| c.is_ascii_alphanumeric()));
        assert!(new_id(IdKind::Job).unwrap().starts_with("job_"));
    }
}
