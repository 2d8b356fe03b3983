//! Helpers shared by the integration tests.

#![allow(dead_code, missing_docs)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::Value;
use x509_parser::prelude::{FromDer, X509Certificate};

/// Every regular file in `dir` with its bytes.
pub fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    std::fs::read_dir(dir)
        .expect("read dir")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.is_file())
        .map(|p| {
            let bytes = std::fs::read(&p).expect("read");
            (p, bytes)
        })
        .collect()
}

/// The DER of the certificate in a PEM file.
pub fn der_of(pem_path: &Path) -> Vec<u8> {
    let text = std::fs::read(pem_path).expect("read pem");
    let (_, pem) = x509_parser::pem::parse_x509_pem(&text).expect("a PEM certificate");
    assert_eq!(pem.label, "CERTIFICATE");
    pem.contents
}

/// Subject and issuer common names of a certificate.
pub fn names(der: &[u8]) -> (String, String) {
    let (_, cert) = X509Certificate::from_der(der).expect("parse certificate");
    let cn = |n: &x509_parser::x509::X509Name<'_>| {
        n.iter_common_name()
            .next()
            .and_then(|c| c.as_str().ok())
            .expect("a common name")
            .to_owned()
    };
    (cn(cert.subject()), cn(cert.issuer()))
}

/// The `access_control` block of a generated zenoh config, read back through zenoh's parser.
pub fn acl_of(config: &zenoh::Config) -> Value {
    serde_json::from_str(&config.get_json("access_control").expect("access_control")).expect("json")
}

/// The key expressions the ACL allows `message` on in `flow` for the subject whose
/// certificate common name is `cn` (following subject -> policy -> rules, as zenoh does).
pub fn allowed(acl: &Value, cn: &str, flow: &str, message: &str) -> Vec<String> {
    let subject_ids: Vec<&str> = acl["subjects"]
        .as_array()
        .expect("subjects")
        .iter()
        .filter(|s| {
            s["cert_common_names"]
                .as_array()
                .is_some_and(|n| n.iter().any(|c| c == cn))
        })
        .filter_map(|s| s["id"].as_str())
        .collect();
    let rule_ids: Vec<String> = acl["policies"]
        .as_array()
        .expect("policies")
        .iter()
        .filter(|p| {
            p["subjects"]
                .as_array()
                .is_some_and(|s| s.iter().any(|id| subject_ids.iter().any(|x| id == x)))
        })
        .flat_map(|p| p["rules"].as_array().cloned().unwrap_or_default())
        .filter_map(|r| r.as_str().map(str::to_owned))
        .collect();
    let mut keys: Vec<String> = acl["rules"]
        .as_array()
        .expect("rules")
        .iter()
        .filter(|r| rule_ids.iter().any(|id| r["id"] == id.as_str()))
        .filter(|r| r["permission"] == "allow")
        .filter(|r| {
            r["flows"]
                .as_array()
                .is_some_and(|f| f.iter().any(|x| x == flow))
        })
        .filter(|r| {
            r["messages"]
                .as_array()
                .is_some_and(|m| m.iter().any(|x| x == message))
        })
        .flat_map(|r| r["key_exprs"].as_array().cloned().unwrap_or_default())
        .filter_map(|k| k.as_str().map(str::to_owned))
        .collect();
    keys.sort();
    keys.dedup();
    keys
}
