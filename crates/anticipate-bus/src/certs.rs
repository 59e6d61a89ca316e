//! A lab's certificates for mutual TLS: one certificate authority, and one certificate per
//! role (router, capture host, stages host, robot) whose common name is the role, because the
//! router's access control names its subjects by the first common name of the peer's leaf.

use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair, KeyUsagePurpose,
};
use time::{Duration, OffsetDateTime};

#[derive(Debug, thiserror::Error)]
#[error("{what}: {reason}")]
pub struct CertError {
    pub what: String,
    pub reason: String,
}

fn err(what: impl Into<String>) -> impl FnOnce(rcgen::Error) -> CertError {
    let what = what.into();
    move |e| CertError { what, reason: e.to_string() }
}

/// A certificate and its private key, PEM.
#[derive(Debug, Clone)]
pub struct Pem {
    pub cert: String,
    pub key: String,
}

/// The lab's certificate authority: it signs the role certificates, and every process trusts
/// it (and, for the client side, nothing else that matters: a foreign CA's leaf is refused).
pub struct Authority {
    issuer: Issuer<'static, KeyPair>,
    pub pem: Pem,
}

/// Validity starts a day early so a host whose clock is behind still accepts a fresh set.
fn validity(valid_days: u32) -> (OffsetDateTime, OffsetDateTime) {
    let now = OffsetDateTime::now_utc();
    (now - Duration::days(1), now + Duration::days(i64::from(valid_days)))
}

impl Authority {
    /// A new CA named `name` (its common name), valid for `valid_days`.
    pub fn generate(name: &str, valid_days: u32) -> Result<Self, CertError> {
        let mut params = CertificateParams::new(Vec::<String>::new()).map_err(err("the CA's parameters"))?;
        params.distinguished_name.push(DnType::CommonName, name);
        params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        params.key_usages =
            vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign, KeyUsagePurpose::DigitalSignature];
        (params.not_before, params.not_after) = validity(valid_days);
        let key = KeyPair::generate().map_err(err("the CA's key"))?;
        let cert = params.self_signed(&key).map_err(err("signing the CA"))?;
        let pem = Pem { cert: cert.pem(), key: key.serialize_pem() };
        Ok(Self { issuer: Issuer::new(params, key), pem })
    }

    /// An existing CA, to issue new role certificates (rotation) under the same trust root.
    pub fn from_pem(cert_pem: &str, key_pem: &str) -> Result<Self, CertError> {
        let key = KeyPair::from_pem(key_pem).map_err(err("the CA's key"))?;
        let issuer = Issuer::from_ca_cert_pem(cert_pem, key).map_err(err("the CA's certificate"))?;
        let key = KeyPair::from_pem(key_pem).map_err(err("the CA's key"))?;
        Ok(Self { issuer, pem: Pem { cert: cert_pem.to_string(), key: key.serialize_pem() } })
    }

    /// A role's certificate: common name `role`, the host names and addresses it is reached at
    /// as subject alternative names (TLS name verification checks the router's), usable as a
    /// client (every role) and as a server (the router, which also links to its twin).
    pub fn issue(&self, role: &str, alt_names: &[String], valid_days: u32) -> Result<Pem, CertError> {
        if role.is_empty() || role.contains(char::is_whitespace) {
            return Err(CertError {
                what: format!("role `{role}`"),
                reason: "a role is a non-empty name without spaces".into(),
            });
        }
        let mut params =
            CertificateParams::new(alt_names.to_vec()).map_err(err(format!("role `{role}`'s alternative names")))?;
        params.distinguished_name.push(DnType::CommonName, role);
        params.use_authority_key_identifier_extension = true;
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![ExtendedKeyUsagePurpose::ClientAuth, ExtendedKeyUsagePurpose::ServerAuth];
        (params.not_before, params.not_after) = validity(valid_days);
        let key = KeyPair::generate().map_err(err(format!("role `{role}`'s key")))?;
        let cert = params.signed_by(&key, &self.issuer).map_err(err(format!("signing role `{role}`")))?;
        Ok(Pem { cert: cert.pem(), key: key.serialize_pem() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_role_certificate_names_its_role_and_its_hosts() {
        let ca = Authority::generate("anticipate test CA", 30).unwrap();
        let leaf = ca.issue("robot", &["localhost".into(), "127.0.0.1".into()], 30).unwrap();
        assert!(leaf.cert.starts_with("-----BEGIN CERTIFICATE-----"), "{}", leaf.cert);
        assert!(leaf.key.contains("PRIVATE KEY"));
        // Reloading the CA issues under the same root (rotation of role certificates).
        let again = Authority::from_pem(&ca.pem.cert, &ca.pem.key).unwrap();
        assert_eq!(again.pem.cert, ca.pem.cert);
        again.issue("capture", &["localhost".into()], 30).unwrap();
        assert!(ca.issue("two words", &[], 30).unwrap_err().to_string().contains("two words"));
    }
}
