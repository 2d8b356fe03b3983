//! The library API other crates' hostile tests use: a CA, a leaf signed by a given CA with a
//! given common name and validity, written to a directory; a CA loaded back from `init`'s
//! files.

mod common;

use common::{der_of, names};
use teleop_certs::{
    CertificateAuthority, InitOptions, LeafSpec, ProfileFiles, Role, Validity, init,
};
use x509_parser::prelude::{FromDer, X509Certificate};

#[test]
fn a_certificate_from_another_ca_does_not_verify_against_the_rigs() {
    let tmp = tempfile::tempdir().expect("tempdir");
    init(&InitOptions::new("r", tmp.path())).expect("init");
    let files = ProfileFiles::new(tmp.path());
    let rig_ca_der = der_of(&files.ca_cert());
    let (_, rig_ca) = X509Certificate::from_der(&rig_ca_der).expect("ca");

    let other = tempfile::tempdir().expect("tempdir");
    let rogue = CertificateAuthority::generate("teleop-r-ca", Validity::days_from_now(10))
        .expect("rogue CA");
    rogue
        .write(other.path(), "rogue-ca", false)
        .expect("write CA");
    let leaf = rogue
        .issue(&LeafSpec::new(
            "teleop-r-master",
            Validity::days_from_now(10),
        ))
        .expect("leaf");
    let (cert, key) = leaf.write(other.path(), "master", false).expect("write");
    assert_eq!(
        std::os::unix::fs::MetadataExt::mode(&std::fs::metadata(&key).expect("meta")) & 0o777,
        0o600
    );
    let der = der_of(&cert);
    // Same names as the real ones...
    assert_eq!(
        names(&der),
        ("teleop-r-master".to_owned(), "teleop-r-ca".to_owned())
    );
    let (_, c) = X509Certificate::from_der(&der).expect("leaf");
    // ...but not signed by the rig's CA.
    assert!(c.verify_signature(Some(rig_ca.public_key())).is_err());
    let rogue_der = der_of(&other.path().join("rogue-ca.pem"));
    let (_, r) = X509Certificate::from_der(&rogue_der).expect("rogue");
    c.verify_signature(Some(r.public_key()))
        .expect("signed by the rogue CA");
    // Writing again refuses, naming the file.
    let e = leaf
        .write(other.path(), "master", false)
        .expect_err("exists");
    assert!(e.to_string().contains("master"), "{e}");
}

#[test]
fn the_rig_ca_loaded_back_signs_a_wrong_name_and_an_expired_certificate() {
    let tmp = tempfile::tempdir().expect("tempdir");
    init(&InitOptions::new("r", tmp.path())).expect("init");
    let files = ProfileFiles::new(tmp.path());
    let ca = CertificateAuthority::load(&files.ca_cert(), &files.ca_key()).expect("load");
    assert_eq!(
        ca.cert_pem(),
        std::fs::read_to_string(files.ca_cert()).expect("read")
    );
    let rig_ca_der = der_of(&files.ca_cert());
    let (_, rig_ca) = X509Certificate::from_der(&rig_ca_der).expect("ca");

    for (cn, validity, valid_now) in [
        ("teleop-r-impostor", Validity::days_from_now(1), true),
        ("teleop-r-master", Validity::expired_days_ago(1), false),
    ] {
        let leaf = ca.issue(&LeafSpec::new(cn, validity)).expect("issue");
        let dir = tempfile::tempdir().expect("tempdir");
        let (cert, _) = leaf.write(dir.path(), "x", false).expect("write");
        let der = der_of(&cert);
        assert_eq!(names(&der), (cn.to_owned(), "teleop-r-ca".to_owned()));
        let (_, c) = X509Certificate::from_der(&der).expect("leaf");
        c.verify_signature(Some(rig_ca.public_key()))
            .expect("signed by the rig's CA");
        assert_eq!(c.validity().is_valid(), valid_now, "{cn}");
    }
    // The names of the real roles, for tests that want them.
    assert_eq!(
        teleop_certs::common_name(&protocol::keys::Rig::new("r").expect("rig"), Role::Operator),
        "teleop-r-operator"
    );
}

#[test]
fn loading_a_missing_ca_names_the_file() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let missing = tmp.path().join("nope.pem");
    let e = CertificateAuthority::load(&missing, &missing).expect_err("missing");
    assert!(e.to_string().contains("nope.pem"), "{e}");
}
