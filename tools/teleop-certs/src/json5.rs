//! A small JSON5 writer: nested objects whose entries may carry `//` comments, identifier
//! keys unquoted, short arrays on one line. Strings and numbers are written by `serde_json`
//! (JSON is a subset of JSON5).

use serde_json::Value;

/// One entry of an object: comment lines, a key and a value.
pub(crate) struct Entry {
    comment: Vec<String>,
    key: &'static str,
    node: Node,
}

/// A value: an object of entries, or a JSON value written as is.
pub(crate) enum Node {
    Object(Vec<Entry>),
    Value(Value),
}

impl Entry {
    pub(crate) fn new(key: &'static str, node: impl Into<Node>) -> Self {
        Self {
            comment: Vec::new(),
            key,
            node: node.into(),
        }
    }

    /// The entry with `text` as its comment (one `//` line per line of `text`).
    pub(crate) fn comment(mut self, text: &str) -> Self {
        self.comment.extend(text.lines().map(str::to_owned));
        self
    }
}

impl From<Value> for Node {
    fn from(v: Value) -> Self {
        Node::Value(v)
    }
}

impl From<Vec<Entry>> for Node {
    fn from(entries: Vec<Entry>) -> Self {
        Node::Object(entries)
    }
}

/// The document: `header` as `//` lines, then the object.
pub(crate) fn write(header: &str, body: &[Entry]) -> String {
    let mut out = String::new();
    for line in header.lines() {
        push_comment(&mut out, 0, line);
    }
    out.push_str("{\n");
    write_entries(&mut out, body, 1);
    out.push_str("}\n");
    out
}

fn push_comment(out: &mut String, depth: usize, line: &str) {
    indent(out, depth);
    if line.is_empty() {
        out.push_str("//\n");
    } else {
        out.push_str("// ");
        out.push_str(line);
        out.push('\n');
    }
}

fn indent(out: &mut String, depth: usize) {
    for _ in 0..depth {
        out.push_str("  ");
    }
}

fn write_entries(out: &mut String, entries: &[Entry], depth: usize) {
    for e in entries {
        for line in &e.comment {
            push_comment(out, depth, line);
        }
        indent(out, depth);
        write_key(out, e.key);
        match &e.node {
            Node::Object(inner) => {
                out.push_str("{\n");
                write_entries(out, inner, depth + 1);
                indent(out, depth);
                out.push('}');
            }
            Node::Value(v) => write_value(out, v, depth),
        }
        out.push_str(",\n");
    }
}

/// Keys of objects written first, in this order (the rest follow alphabetically): the
/// ACL's parts in reading order, an entry's id first.
const KEY_ORDER: &[&str] = &[
    "id",
    "enabled",
    "default_permission",
    "subjects",
    "cert_common_names",
    "zids",
    "link_protocols",
    "rules",
    "messages",
    "flows",
    "permission",
    "key_exprs",
    "policies",
];

/// Lines longer than this are split (arrays of scalars only).
const WIDTH: usize = 100;

fn write_value(out: &mut String, v: &Value, depth: usize) {
    match v {
        Value::Array(items) if items.iter().all(|i| !i.is_array() && !i.is_object()) => {
            let inline = format!(
                "[{}]",
                items
                    .iter()
                    .map(Value::to_string)
                    .collect::<Vec<_>>()
                    .join(", ")
            );
            let column = out.len() - out.rfind('\n').map_or(0, |i| i + 1);
            if items.is_empty() || column + inline.len() <= WIDTH {
                out.push_str(&inline);
            } else {
                out.push_str("[\n");
                for item in items {
                    indent(out, depth + 1);
                    out.push_str(&item.to_string());
                    out.push_str(",\n");
                }
                indent(out, depth);
                out.push(']');
            }
        }
        Value::Array(items) => {
            out.push_str("[\n");
            for item in items {
                indent(out, depth + 1);
                write_value(out, item, depth + 1);
                out.push_str(",\n");
            }
            indent(out, depth);
            out.push(']');
        }
        Value::Object(map) => {
            let rank = |k: &str| {
                KEY_ORDER
                    .iter()
                    .position(|o| *o == k)
                    .unwrap_or(KEY_ORDER.len())
            };
            let mut keys: Vec<&String> = map.keys().collect();
            keys.sort_by(|a, b| (rank(a), *a).cmp(&(rank(b), *b)));
            out.push_str("{\n");
            for k in keys {
                indent(out, depth + 1);
                write_key(out, k);
                write_value(out, &map[k], depth + 1);
                out.push_str(",\n");
            }
            indent(out, depth);
            out.push('}');
        }
        scalar => out.push_str(&scalar.to_string()),
    }
}

/// `key: `, unquoted when it is an identifier (JSON5), JSON-quoted otherwise.
fn write_key(out: &mut String, key: &str) {
    let ident = key
        .chars()
        .next()
        .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && key.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
    if ident {
        out.push_str(key);
    } else {
        out.push_str(&Value::from(key).to_string());
    }
    out.push_str(": ");
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn comments_nest_and_values_are_json() {
        let doc = write(
            "head",
            &[
                Entry::new("mode", json!("peer")).comment("the mode"),
                Entry::new(
                    "link",
                    vec![Entry::new("protocols", json!(["quic"])).comment("a\nb")],
                ),
                Entry::new("rules", json!([{ "id": "x\"y" }])),
            ],
        );
        assert!(doc.starts_with("// head\n{\n  // the mode\n  mode: \"peer\",\n"));
        assert!(doc.contains("    // a\n    // b\n    protocols: [\"quic\"],\n"));
        assert!(doc.contains("id: \"x\\\"y\""), "{doc}");
    }
}
