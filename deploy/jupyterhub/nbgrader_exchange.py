"""nbgrader's submit step for a shared exchange: atomic, private, regular files only.

nbgrader 0.9's ``ExchangeSubmit`` copies a student's folder straight into
``inbound/<student>+<assignment>+<timestamp>+<random>``: a server killed in the middle leaves a
half-written submission under its final name, and ``nbgrader collect`` takes it as the student's
latest. It also leaves every submitted file world-readable (mode 644; only the random name hides
it) and follows symbolic links while copying.

``AtomicExchangeSubmit`` keeps nbgrader's names, checks and cache, and changes the copy:

- it is written under a hidden name (``.partial-<final name>``, which collect's pattern
  ``<student>+<assignment>+*`` never matches), completed (``timestamp.txt``, secret, modes), and
  only then renamed to the final name: one ``rename(2)`` in the same folder, so the submission is
  either whole or absent;
- only regular files and folders are copied (no symbolic links, FIFOs or devices);
- files get mode 640 and folders 750: the student and the group of ``inbound`` (the
  instructors' group, which ``inbound``'s set-group-id bit gives to every submission) can read
  them, other students cannot, even knowing the name;
- the submission is named after the unix user who runs it: nbgrader's ``--student`` option would
  let a student submit in another's name.

``OwnerCheckedExchangeCollect`` is nbgrader's collect, except that a submission whose folder is
not owned by the student it is named after is not collected (nbgrader only logs "cheating
attempt?" and collects it): ``inbound`` is writable by every student, so anyone could otherwise
drop ``<other student>+<assignment>+<a later time>+x`` there and have it graded as the other's latest.

Enabled by ``c.ExchangeFactory.submit = "butterfly_edu_exchange.AtomicExchangeSubmit"`` and
``c.ExchangeFactory.collect = "butterfly_edu_exchange.OwnerCheckedExchangeCollect"`` (written by
``build-env.sh``, which installs this file as the module ``butterfly_edu_exchange``).

Examples
--------
>>> from butterfly_edu_exchange import AtomicExchangeSubmit, PARTIAL_PREFIX  # doctest: +SKIP
>>> PARTIAL_PREFIX                                                            # doctest: +SKIP
'.partial-'
"""
import glob
import os
import pwd
import secrets
import shutil
import stat

from nbgrader.api import Gradebook, MissingEntry
from nbgrader.exchange.default.collect import ExchangeCollect, groupby
from nbgrader.exchange.default.submit import ExchangeSubmit
from nbgrader.utils import check_mode

#: Prefix of a submission that is still being written.
PARTIAL_PREFIX = ".partial-"
FILE_MODE = 0o640
DIR_MODE = 0o750  # a student outside the group cannot keep set-group-id; the group is set already


def _copy_regular(src, dest, ignore):
    """Copy the tree ``src`` to the new folder ``dest``: regular files and folders only."""
    os.mkdir(dest, 0o700)
    names = sorted(os.listdir(src))
    ignored = set(ignore(src, names))
    for name in names:
        if name in ignored:
            continue
        source, target = os.path.join(src, name), os.path.join(dest, name)
        mode = os.lstat(source).st_mode
        if stat.S_ISDIR(mode):
            _copy_regular(source, target, ignore)
        elif stat.S_ISREG(mode):
            # O_NOFOLLOW: a file swapped for a link after lstat is refused, not followed
            fd = os.open(source, os.O_RDONLY | os.O_NOFOLLOW)
            with os.fdopen(fd, "rb") as reader, open(target, "xb") as writer:
                shutil.copyfileobj(reader, writer, 1 << 20)


class AtomicExchangeSubmit(ExchangeSubmit):
    """``nbgrader submit`` that writes under a hidden name and renames when complete."""

    def init_dest(self):
        self.coursedir.student_id = pwd.getpwuid(os.getuid()).pw_name  # never another student's name
        super().init_dest()

    def do_copy(self, src, dest, log=None):
        """Copy like nbgrader (ignore globs, size limits) but regular files only, links not followed."""
        from nbgrader.utils import ignore_patterns

        size = self.get_size(src)
        if size > 1000 * self.coursedir.max_dir_size:
            raise RuntimeError(f"Directory size is too big. Size is {size}, "
                               f"maximum size is {1000 * self.coursedir.max_dir_size}")
        _copy_regular(src, dest, ignore_patterns(exclude=self.coursedir.ignore, include=self.coursedir.include,
                                                 max_file_size=self.coursedir.max_file_size, log=self.log))

    def copy_files(self):
        self.init_release()
        submission_secret = secrets.token_hex(64)
        final_path = os.path.join(self.inbound_path, self.assignment_filename)
        partial_path = os.path.join(self.inbound_path, PARTIAL_PREFIX + self.assignment_filename)
        if self.add_random_string:
            cache_path = os.path.join(self.cache_path, self.assignment_filename.rsplit("+", 1)[0])
        else:
            cache_path = os.path.join(self.cache_path, self.assignment_filename)
        self.log.info("Source: %s", self.src_path)
        self.log.info("Destination: %s", final_path)

        self.check_filename_diff()
        self.do_copy(self.src_path, partial_path)
        for name, text in (("timestamp.txt", self.timestamp), ("submission_secret.txt", submission_secret)):
            with open(os.path.join(partial_path, name), "x") as handle:
                handle.write(text)
        # the group comes from inbound's set-group-id bit (a student cannot chown to a group of others)
        for folder, _, files in os.walk(partial_path):
            for name in files:
                os.chmod(os.path.join(folder, name), FILE_MODE)
            os.chmod(folder, DIR_MODE)
        for folder, _, files in os.walk(partial_path):  # everything is on disk before the name appears
            for name in files:
                with open(os.path.join(folder, name), "rb") as handle:
                    os.fsync(handle.fileno())
        os.rename(partial_path, final_path)

        # the student's own cache (for the list of submissions and for fetching feedback), as nbgrader does
        os.makedirs(self.cache_path, exist_ok=True)
        self.do_copy(self.src_path, cache_path)
        with open(os.path.join(cache_path, "timestamp.txt"), "w") as handle:
            handle.write(self.timestamp)
        with open(os.path.join(cache_path, "submission_secret.txt"), "w") as handle:
            handle.write(submission_secret)
        self.log.info("Submitted as: %s %s %s", self.coursedir.course_id, self.coursedir.assignment_id,
                      self.timestamp)


class OwnerCheckedExchangeCollect(ExchangeCollect):
    """``nbgrader collect`` that skips submissions not owned by the student they are named after."""

    def _owned_by_student(self, path, username):
        try:
            return os.stat(path).st_uid == pwd.getpwnam(username).pw_uid
        except (KeyError, OSError):
            return False

    def init_src(self):
        if self.coursedir.course_id == "":
            self.fail("No course id specified. Re-run with --course flag.")
        self.course_path = os.path.join(self.root, self.coursedir.course_id)
        self.inbound_path = os.path.join(self.course_path, "inbound")
        if not os.path.isdir(self.inbound_path):
            self.fail("Course not found: {}".format(self.inbound_path))
        if not check_mode(self.inbound_path, read=True, execute=True):
            self.fail("You don't have read permissions for the directory: {}".format(self.inbound_path))
        student_id = self.coursedir.student_id if self.coursedir.student_id else "*"
        pattern = os.path.join(self.inbound_path, "{}+{}+*".format(student_id, self.coursedir.assignment_id))
        records = []
        for path in glob.glob(pattern):
            record = self._path_to_record(path)
            if self._owned_by_student(path, record["username"]):
                records.append(record)
            else:
                self.log.error("NOT collected: %s is named after %s but not owned by that user", path,
                               record["username"])
        usergroups = groupby(records, lambda item: item["username"])
        with Gradebook(self.coursedir.db_url, self.coursedir.course_id) as gb:
            try:
                self.duedate = gb.find_assignment(self.coursedir.assignment_id).duedate
            except MissingEntry:
                self.duedate = None
        if self.duedate is None or not self.before_duedate:
            self.src_records = [self._sort_by_timestamp(v)[0] for v in usergroups.values()]
        else:
            self.src_records = []
            for group in usergroups.values():
                ordered = self._sort_by_timestamp(group)
                before = [r for r in ordered if r["timestamp"] <= self.duedate]
                self.src_records.append(before[0] if before else ordered[0])
