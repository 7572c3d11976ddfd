//! A secured fabric: TLS with client certificates, a user/password per role, and the router's
//! access control by role (`deploy/compose/zenoh/router.json5`, the one place the policy is
//! written; `certs.sh` renders the same templates for the compose cluster).
//!
//! `cemd up --secure` makes a fresh certificate authority, one certificate and password per role
//! and the rendered Zenoh configs in `<run_dir>/security/` ([`generate`]); `cemd up --zenoh-config
//! DIR` takes them from a directory made beforehand ([`Configs::from_dir`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use rand::{Rng, SeedableRng};

/// The router's template: TLS only, mutual TLS, the usrpwd dictionary and the access control.
pub const ROUTER_TEMPLATE: &str = include_str!("../compose/zenoh/router.json5");
/// A component's template (learner, reward server, actor).
pub const CLIENT_TEMPLATE: &str = include_str!("../compose/zenoh/client.json5");
/// A read-only monitor's template.
pub const MONITOR_TEMPLATE: &str = include_str!("../compose/zenoh/monitor.json5");

/// The identities the router's access control knows: certificate common name = user name = role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Role {
    Learner,
    RewardServer,
    Actor,
    Monitor,
}

impl Role {
    pub const ALL: [Role; 4] = [Role::Learner, Role::RewardServer, Role::Actor, Role::Monitor];

    pub fn as_str(self) -> &'static str {
        match self {
            Role::Learner => "learner",
            Role::RewardServer => "reward-server",
            Role::Actor => "actor",
            Role::Monitor => "monitor",
        }
    }

    /// The role a launcher component (`actor`, `reward-server`, `learner`) runs as.
    pub fn of_component(kind: &str) -> anyhow::Result<Role> {
        Role::ALL
            .into_iter()
            .find(|r| r.as_str() == kind && *r != Role::Monitor)
            .with_context(|| format!("no security role for component `{kind}`"))
    }
}

/// The Zenoh config files of a secured run: the router's and one per role.
#[derive(Debug, Clone, PartialEq)]
pub struct Configs {
    pub router: PathBuf,
    pub roles: BTreeMap<Role, PathBuf>,
}

impl Configs {
    /// `DIR/router.json5` and `DIR/<role>.json5` for learner, reward-server and actor (as
    /// `certs.sh OUTDIR` writes them under `OUTDIR/local/`); refused, naming the file, if one is
    /// missing.
    pub fn from_dir(dir: &Path) -> anyhow::Result<Configs> {
        let file = |name: &str| -> anyhow::Result<PathBuf> {
            let path = dir.join(format!("{name}.json5"));
            anyhow::ensure!(
                path.is_file(),
                "the zenoh config directory {} has no {name}.json5",
                dir.display()
            );
            Ok(path)
        };
        let mut roles = BTreeMap::new();
        for role in [Role::Learner, Role::RewardServer, Role::Actor] {
            roles.insert(role, file(role.as_str())?);
        }
        Ok(Configs { router: file("router")?, roles })
    }

    pub fn of(&self, role: Role) -> anyhow::Result<&Path> {
        self.roles
            .get(&role)
            .map(PathBuf::as_path)
            .with_context(|| format!("no zenoh config for {}", role.as_str()))
    }
}

/// Fills a template's `@NAME@` placeholders; a placeholder left unfilled is an error.
pub fn render(template: &str, vars: &[(&str, &str)]) -> anyhow::Result<String> {
    let mut out = template.to_string();
    for (name, value) in vars {
        out = out.replace(&format!("@{name}@"), value);
    }
    // Comments may mention placeholders; only what remains outside them counts.
    let code: String = out.lines().filter(|l| !l.trim_start().starts_with("//")).collect();
    if let Some(start) = code.find('@') {
        let rest = &code[start + 1..];
        if let Some(end) = rest.find('@') {
            let name = &rest[..end];
            if !name.is_empty() && name.chars().all(|c| c.is_ascii_uppercase() || c == '_') {
                anyhow::bail!("zenoh config template: placeholder @{name}@ has no value");
            }
        }
    }
    Ok(out)
}

/// What [`generate`] made.
#[derive(Debug, Clone)]
pub struct Generated {
    pub dir: PathBuf,
    pub configs: Configs,
    /// The monitor's config (read-only role), for tools that watch the run.
    pub monitor: PathBuf,
    pub passwords: BTreeMap<Role, String>,
}

/// A certificate authority, the router's certificate (valid for `router_names`: DNS names or IP
/// addresses that clients connect to), one client certificate and password per role, the
/// router's usrpwd dictionary, and every config rendered for a router listening on `listen`
/// (`tls/host:port`) that clients reach at `connect`. Private keys are written readable by the
/// owner only.
pub fn generate(
    dir: &Path,
    router_names: &[&str],
    listen: &str,
    connect: &str,
    seed: Option<u64>,
) -> anyhow::Result<Generated> {
    use rcgen::{
        BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, KeyPair, KeyUsagePurpose,
    };

    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let write = |name: &str, text: &str, secret: bool| -> anyhow::Result<()> {
        let path = dir.join(name);
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
        if secret {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600))?;
        }
        Ok(())
    };

    let mut ca_params = CertificateParams::new(Vec::<String>::new())?;
    ca_params.distinguished_name.push(DnType::CommonName, "cemd run CA");
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca_params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let ca_key = KeyPair::generate()?;
    let ca = ca_params.self_signed(&ca_key)?;
    write("ca.pem", &ca.pem(), false)?;
    let issuer = rcgen::Issuer::new(ca_params, ca_key);

    let leaf = |cn: &str, names: Vec<String>, file: &str| -> anyhow::Result<()> {
        let mut params = CertificateParams::new(names)?;
        params.distinguished_name.push(DnType::CommonName, cn);
        params.extended_key_usages =
            vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
        let key = KeyPair::generate()?;
        let cert = params.signed_by(&key, &issuer)?;
        write(&format!("{file}.pem"), &cert.pem(), false)?;
        write(&format!("{file}-key.pem"), &key.serialize_pem(), true)?;
        Ok(())
    };
    leaf("router", router_names.iter().map(|s| s.to_string()).collect(), "router")?;

    let mut rng = match seed {
        Some(s) => rand_chacha::ChaCha20Rng::seed_from_u64(s),
        None => rand_chacha::ChaCha20Rng::from_os_rng(),
    };
    let mut passwords = BTreeMap::new();
    let mut dictionary = String::new();
    for role in Role::ALL {
        leaf(role.as_str(), Vec::new(), role.as_str())?;
        let password: String = (0..24).map(|_| rng.sample(rand::distr::Alphanumeric) as char).collect();
        dictionary.push_str(&format!("{}:{password}\n", role.as_str()));
        passwords.insert(role, password);
    }
    write("usrpwd.txt", &dictionary, true)?;

    let certs = dir.display().to_string();
    write("router.json5", &render(ROUTER_TEMPLATE, &[("CERTS", &certs), ("LISTEN", listen)])?, false)?;
    let mut roles = BTreeMap::new();
    for role in [Role::Learner, Role::RewardServer, Role::Actor] {
        let text = render(
            CLIENT_TEMPLATE,
            &[
                ("CERTS", &certs),
                ("ROLE", role.as_str()),
                ("PASSWORD", &passwords[&role]),
                ("ROUTER", connect),
            ],
        )?;
        let name = format!("{}.json5", role.as_str());
        write(&name, &text, true)?;
        roles.insert(role, dir.join(name));
    }
    let monitor_text =
        render(MONITOR_TEMPLATE, &[("CERTS", &certs), ("PASSWORD", &passwords[&Role::Monitor])])?
            .replace("tls/localhost:7447", connect);
    write("monitor.json5", &monitor_text, true)?;
    Ok(Generated {
        dir: dir.to_path_buf(),
        configs: Configs { router: dir.join("router.json5"), roles },
        monitor: dir.join("monitor.json5"),
        passwords,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_template_placeholder_is_filled_or_refused() {
        let vars = [("CERTS", "/c"), ("LISTEN", "tls/0.0.0.0:7447")];
        let text = render(ROUTER_TEMPLATE, &vars).unwrap();
        assert!(text.contains("\"/c/router.pem\"") && text.contains("tls/0.0.0.0:7447"));
        let err = render(ROUTER_TEMPLATE, &vars[..1]).unwrap_err().to_string();
        assert!(err.contains("@LISTEN@"), "{err}");
        let err = render(CLIENT_TEMPLATE, &[("CERTS", "/c"), ("ROLE", "actor")]).unwrap_err().to_string();
        assert!(err.contains("has no value"), "{err}");
    }

    #[test]
    fn the_rendered_configs_parse_as_zenoh_configs_with_the_policy() {
        let dir = tempfile::tempdir().unwrap();
        let made = generate(
            dir.path(),
            &["127.0.0.1", "localhost"],
            "tls/127.0.0.1:7999",
            "tls/127.0.0.1:7999",
            Some(3),
        )
        .unwrap();
        let router = zenoh::Config::from_file(&made.configs.router).unwrap();
        assert_eq!(router.get_json("access_control/default_permission").unwrap(), "\"deny\"");
        for role in [Role::Learner, Role::RewardServer, Role::Actor] {
            let cfg = zenoh::Config::from_file(made.configs.of(role).unwrap()).unwrap();
            assert_eq!(cfg.get_json("transport/auth/usrpwd/user").unwrap(), format!("\"{}\"", role.as_str()));
            let cert = cfg.get_json("transport/link/tls/connect_certificate").unwrap();
            assert!(cert.contains(&format!("{}.pem", role.as_str())), "{cert}");
        }
        let dictionary = std::fs::read_to_string(dir.path().join("usrpwd.txt")).unwrap();
        assert_eq!(dictionary.lines().count(), 4);
        assert_eq!(Configs::from_dir(dir.path()).unwrap().router, made.configs.router);
    }
}
