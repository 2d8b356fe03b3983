//! The `access_control` block of every peer's Zenoh configuration (schema of zenoh 1.10.2,
//! `zenoh-config` `AclConfig`; semantics in `zenoh/src/net/routing/interceptor/
//! access_control.rs` and `authorization.rs`).
//!
//! How zenoh applies it: each unicast transport (one per remote peer) gets an ingress and an
//! egress filter. The *subject* is always the **remote** peer, matched on the properties of
//! that transport (here the common name of the certificate it presented, on a `quic` link).
//! Ingress filters what the remote sends us, egress what we send to it. A rule allows a
//! message when one of its key expressions *includes* the message's key expression; with
//! `default_permission: "deny"` everything else is dropped, including everything from a peer
//! that matches no subject.
//!
//! For every role `R` of the rig, the rules of subject `R` are, with `R`'s
//! [`Permissions`](crate::Permissions):
//!
//! | flow | message | key expressions |
//! |---|---|---|
//! | ingress | `put` | what `R` publishes |
//! | ingress | `declare_subscriber` | what `R` subscribes to (each key exactly, and as the stations subscribe: root chunk `*`) |
//! | ingress | `liveliness_token` | `R`'s own token only |
//! | ingress | `declare_liveliness_subscriber` / `liveliness_query` | what `R` watches / queries |
//! | egress | `put` | what `R` subscribes to |
//! | egress | `declare_subscriber` | the other roles' subscriptions that match what `R` publishes |
//! | egress | `liveliness_token` | what `R` watches or queries |
//! | egress | `declare_liveliness_subscriber` / `liveliness_query` | the other roles' that match `R`'s token |
//!
//! Nothing else is allowed (no `delete`, `query`, `reply`, `declare_queryable`: the stations
//! use none; a liveliness query is answered with `liveliness_token` declarations, not
//! replies). Every peer carries the same block, so a message passes only if the sender's
//! egress and the receiver's ingress both allow it.

use std::collections::BTreeSet;

use protocol::keys::Rig;
use serde_json::{Value, json};

use crate::role::{Role, common_name, intersects};

/// `keys` and, for each, the form the stations subscribe with
/// ([`protocol::keys::subscription`]: the root chunk a wildcard, so that a declaration lost on
/// a lossy link can be sent again). Only subscriptions are widened; puts stay on the exact keys.
fn with_wild_root(keys: &[String]) -> Vec<String> {
    keys.iter()
        .flat_map(|k| [k.clone(), protocol::keys::subscription(k)])
        .collect()
}

/// How the peer of a role is recognised in the ACL's `subjects`.
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum Subject {
    /// By the common name of its TLS certificate, on `quic` links only (the secure profile).
    CertCommonName(String),
    /// By its Zenoh id, on any link. **Not authenticated** (zenoh's own warning): for tests of
    /// the rules over plain TCP only, never for a deployment.
    ZenohId(String),
}

/// The `access_control` value (JSON) for `roles` of `rig`, every role recognised by its
/// certificate common name ([`common_name`]).
///
/// ```
/// use protocol::keys::Rig;
/// use teleop_certs::{Role, access_control};
/// let acl = access_control(&Rig::new("r").unwrap(), &[Role::Master, Role::Slave]);
/// assert_eq!(acl["default_permission"], "deny");
/// assert_eq!(acl["subjects"][0]["cert_common_names"][0], "teleop-r-master");
/// ```
#[must_use]
pub fn access_control(rig: &Rig, roles: &[Role]) -> Value {
    access_control_with(rig, roles, |role| {
        Subject::CertCommonName(common_name(rig, role))
    })
}

/// The `access_control` value (JSON) for `roles` of `rig`, each role recognised as `subject`
/// says.
#[must_use]
pub fn access_control_with(rig: &Rig, roles: &[Role], subject: impl Fn(Role) -> Subject) -> Value {
    let roles: Vec<Role> = roles
        .iter()
        .copied()
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let perms: Vec<_> = roles.iter().map(|r| (*r, r.permissions(rig))).collect();
    let mut rules = Vec::new();
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    for (role, p) in &perms {
        let others = || perms.iter().filter(move |(r, _)| r != role).map(|(_, p)| p);
        // The other roles' subscriptions that can match something this role publishes.
        let their_subs: Vec<String> = others()
            .flat_map(|o| o.subscribes.iter())
            .filter(|k| p.puts.iter().any(|mine| intersects(k, mine)))
            .cloned()
            .collect();
        let their_live_subs: Vec<String> = others()
            .flat_map(|o| o.liveliness_subscribes.iter())
            .filter(|k| intersects(k, &p.token))
            .cloned()
            .collect();
        let their_live_queries: Vec<String> = others()
            .flat_map(|o| o.liveliness_queries.iter())
            .filter(|k| intersects(k, &p.token))
            .cloned()
            .collect();
        let watched: Vec<String> = p
            .liveliness_subscribes
            .iter()
            .chain(&p.liveliness_queries)
            .cloned()
            .collect();
        let table: [(&str, &str, Vec<String>); 10] = [
            ("ingress", "put", p.puts.clone()),
            (
                "ingress",
                "declare_subscriber",
                with_wild_root(&p.subscribes),
            ),
            ("ingress", "liveliness_token", vec![p.token.clone()]),
            (
                "ingress",
                "declare_liveliness_subscriber",
                with_wild_root(&p.liveliness_subscribes),
            ),
            ("ingress", "liveliness_query", p.liveliness_queries.clone()),
            ("egress", "put", p.subscribes.clone()),
            ("egress", "declare_subscriber", with_wild_root(&their_subs)),
            ("egress", "liveliness_token", watched),
            (
                "egress",
                "declare_liveliness_subscriber",
                with_wild_root(&their_live_subs),
            ),
            ("egress", "liveliness_query", their_live_queries),
        ];
        let mut ids = Vec::new();
        for (flow, message, keys) in table {
            let keys: BTreeSet<String> = keys.into_iter().collect();
            if keys.is_empty() {
                // zenoh rejects an empty `key_exprs` list; no rule is a deny.
                continue;
            }
            let id = format!("{role}-{flow}-{message}");
            rules.push(json!({
                "id": id,
                "messages": [message],
                "flows": [flow],
                "permission": "allow",
                "key_exprs": keys,
            }));
            ids.push(id);
        }
        subjects.push(match subject(*role) {
            Subject::CertCommonName(cn) => json!({
                "id": role.as_str(),
                "cert_common_names": [cn],
                "link_protocols": ["quic"],
            }),
            Subject::ZenohId(zid) => json!({ "id": role.as_str(), "zids": [zid] }),
        });
        policies.push(json!({
            "id": role.as_str(),
            "rules": ids,
            "subjects": [role.as_str()],
        }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keys_of<'a>(acl: &'a Value, id: &str) -> Vec<&'a str> {
        acl["rules"]
            .as_array()
            .expect("rules")
            .iter()
            .find(|r| r["id"] == id)
            .map(|r| {
                r["key_exprs"]
                    .as_array()
                    .expect("keys")
                    .iter()
                    .filter_map(Value::as_str)
                    .collect()
            })
            .unwrap_or_default()
    }

    #[test]
    fn only_the_master_may_send_setpoints_and_only_the_slave_states() {
        let rig = Rig::new("r").expect("valid");
        let acl = access_control(&rig, Role::DEFAULT);
        assert!(keys_of(&acl, "master-ingress-put").contains(&"teleop/r/master/setpoint"));
        assert!(!keys_of(&acl, "operator-ingress-put").contains(&"teleop/r/master/setpoint"));
        assert!(!keys_of(&acl, "slave-ingress-put").contains(&"teleop/r/master/setpoint"));
        assert!(keys_of(&acl, "slave-ingress-put").contains(&"teleop/r/slave/state"));
        assert_eq!(
            keys_of(&acl, "operator-ingress-put"),
            ["teleop/r/operator/command"]
        );
        assert_eq!(
            keys_of(&acl, "operator-ingress-liveliness_token"),
            ["teleop/r/alive/operator"]
        );
        // The slave's state goes to the master and the operator, its subscription to the
        // setpoints to the master only.
        assert!(keys_of(&acl, "master-egress-put").contains(&"teleop/r/slave/state"));
        assert!(keys_of(&acl, "operator-egress-put").contains(&"teleop/r/slave/state"));
        assert!(
            keys_of(&acl, "master-egress-declare_subscriber").contains(&"teleop/r/master/setpoint")
        );
        assert!(
            !keys_of(&acl, "operator-egress-declare_subscriber")
                .contains(&"teleop/r/master/setpoint")
        );
        // The operator's `health/*` subscription is declared to both stations.
        for station in ["master", "slave"] {
            assert!(
                keys_of(&acl, &format!("{station}-egress-declare_subscriber"))
                    .contains(&"teleop/r/health/*")
            );
        }
        // The operator's liveliness query reaches both stations.
        assert_eq!(
            keys_of(&acl, "slave-egress-liveliness_query"),
            ["teleop/r/alive/*"]
        );
    }

    #[test]
    fn a_role_left_out_has_no_subject_and_no_rule() {
        let rig = Rig::new("r").expect("valid");
        let acl = access_control(&rig, &[Role::Master, Role::Slave]);
        let text = acl.to_string();
        assert!(!text.contains("operator\""), "{text}");
        assert_eq!(acl["subjects"].as_array().map(Vec::len), Some(2));
        // No empty key list anywhere (zenoh rejects them).
        for r in acl["rules"].as_array().expect("rules") {
            assert!(!r["key_exprs"].as_array().expect("keys").is_empty(), "{r}");
        }
    }
}
