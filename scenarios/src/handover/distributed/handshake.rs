//! The start-up handshake: every role announces itself with the roles it has heard; the run
//! starts when every role has heard every other (see [`super::Hello`]).

use super::*;

/// Every role of a run of `scenario`: `sim`, `application`, one `system:NAME` per system,
/// and `recorder` when one takes part.
fn roles_of(scenario: &Scenario, recorder: bool) -> Vec<String> {
    let mut roles = vec!["sim".to_string(), "application".to_string()];
    roles.extend(
        scenario
            .model
            .systems()
            .iter()
            .map(|s| format!("system:{s}")),
    );
    if recorder {
        roles.push("recorder".to_string());
    }
    roles
}

/// One role's side of the start-up handshake: it announces itself with the roles it has
/// heard, and learns what each of the others has heard.
pub(super) struct Handshake {
    role: String,
    roles: Vec<String>,
    heard: BTreeMap<String, Vec<String>>,
    next_hello: Instant,
}

impl Handshake {
    fn new(role: &str, scenario: &Scenario, recorder: bool) -> Self {
        Self {
            role: role.to_string(),
            roles: roles_of(scenario, recorder),
            heard: BTreeMap::new(),
            next_hello: Instant::now(),
        }
    }

    /// Takes in the hellos received, and announces this role when due (every 100 ms).
    fn exchange(&mut self, mail: &mut Mailbox<'_>) -> anyhow::Result<()> {
        let keys: Vec<String> = mail
            .queues
            .keys()
            .filter(|k| k.starts_with("hello/"))
            .cloned()
            .collect();
        for key in keys {
            while let Some(hello) = mail.take::<Hello>(&key) {
                if hello.role != self.role {
                    self.heard.insert(hello.role, hello.heard);
                }
            }
        }
        if Instant::now() >= self.next_hello {
            let hello = Hello {
                role: self.role.clone(),
                heard: self.heard.keys().cloned().collect(),
            };
            mail.put(&format!("hello/{}", self.role.replace(':', "_")), &hello)?;
            self.next_hello = Instant::now() + Duration::from_millis(100);
        }
        Ok(())
    }

    /// Each other role and what it lacks: `None` unheard, else the roles it has not heard.
    fn lacking(&self) -> impl Iterator<Item = (&str, Option<Vec<&str>>)> {
        self.roles.iter().filter(|r| **r != self.role).map(|r| {
            let lacking = self.heard.get(r).map(|theirs| {
                self.roles
                    .iter()
                    .filter(|o| *o != r && !theirs.contains(o))
                    .map(String::as_str)
                    .collect::<Vec<_>>()
            });
            (r.as_str(), lacking)
        })
    }

    /// Every role has heard every other role (this one included).
    pub(super) fn all_heard_all(&self) -> bool {
        self.lacking()
            .all(|(_, lacking)| lacking.is_some_and(|l| l.is_empty()))
    }

    /// What the handshake still waits for, in words.
    fn missing(&self) -> String {
        let missing: Vec<String> = self
            .lacking()
            .filter_map(|(r, lacking)| match lacking {
                None => Some(format!("{r} unheard")),
                Some(l) if !l.is_empty() => Some(format!("{r} has not heard {l:?}")),
                Some(_) => None,
            })
            .collect();
        missing.join("; ")
    }
}

/// Takes part in the handshake as `role` until `started` says the run is under way (the
/// sim: when every role has heard every other; the others: when the run's first message
/// for them arrives).
pub(super) fn announce(
    mail: &mut Mailbox<'_>,
    role: &str,
    scenario: &Scenario,
    started: impl Fn(&Mailbox<'_>, &Handshake) -> bool,
) -> anyhow::Result<()> {
    let deadline = Instant::now() + Duration::from_secs_f64(mail.settings.peer_timeout_secs);
    let mut handshake = Handshake::new(role, scenario, mail.settings.recorder);
    loop {
        handshake.exchange(mail)?;
        if started(mail, &handshake) {
            return Ok(());
        }
        if Instant::now() >= deadline {
            bail!(
                "{role}: the run did not start within {} s (handshake: {})",
                mail.settings.peer_timeout_secs,
                handshake.missing()
            );
        }
        mail.pump(Duration::from_millis(20), None)?;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn handshake(role: &str) -> Handshake {
        Handshake {
            role: role.into(),
            roles: vec![
                "sim".into(),
                "application".into(),
                "system:a".into(),
                "system:b".into(),
            ],
            heard: BTreeMap::new(),
            next_hello: Instant::now(),
        }
    }

    #[test]
    fn the_run_starts_only_when_every_role_heard_every_other() {
        let mut h = handshake("sim");
        let all = |except: &str| -> Vec<String> {
            ["sim", "application", "system:a", "system:b"]
                .iter()
                .filter(|r| **r != except)
                .map(|r| (*r).to_string())
                .collect()
        };
        assert!(!h.all_heard_all());
        h.heard.insert("application".into(), all("application"));
        h.heard.insert("system:a".into(), all("system:a"));
        assert!(!h.all_heard_all(), "system:b unheard");
        assert!(h.missing().contains("system:b unheard"), "{}", h.missing());
        // system:b heard everyone but the sim: the sim's steps may not reach it yet.
        h.heard.insert(
            "system:b".into(),
            vec!["application".into(), "system:a".into()],
        );
        assert!(!h.all_heard_all());
        assert!(
            h.missing().contains("system:b has not heard [\"sim\"]"),
            "{}",
            h.missing()
        );
        h.heard.insert("system:b".into(), all("system:b"));
        assert!(h.all_heard_all());
    }
}
