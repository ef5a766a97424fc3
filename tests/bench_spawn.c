/*
 * bench_spawn.c — runs a command N times (fork + execvp, output to /dev/null) and prints
 * the median and minimum wall time from fork to exit, the median CPU time (user + system,
 * from wait4's rusage) and the largest peak RSS, for tests/bench_startup.sh:
 *   bench_spawn N COMMAND [ARG...]
 *   -> "wall_med_ms wall_min_ms cpu_med_ms maxrss_kb"   (exit 1 if a run fails)
 */
#define _GNU_SOURCE
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

static int cmp(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return (x > y) - (x < y);
}

static double now_ms(void)
{
	struct timespec t;
	clock_gettime(CLOCK_MONOTONIC, &t);
	return t.tv_sec * 1e3 + t.tv_nsec / 1e6;
}

int main(int argc, char **argv)
{
	int n = argc > 2 ? atoi(argv[1]) : 0;
	if (n < 1 || n > 10000) {
		fprintf(stderr, "usage: bench_spawn N COMMAND [ARG...]\n");
		return 2;
	}
	double *wall = calloc((size_t)n, sizeof *wall), *cpu = calloc((size_t)n, sizeof *cpu);
	long maxrss = 0;
	if (!wall || !cpu)
		return 2;
	for (int i = 0; i < n; i++) {
		double t0 = now_ms();
		pid_t pid = fork();
		if (pid < 0) {
			perror("fork");
			return 1;
		}
		if (pid == 0) {
			int fd = open("/dev/null", O_WRONLY);
			dup2(fd, 1);
			execvp(argv[2], argv + 2);
			_exit(127);
		}
		int st;
		struct rusage ru;
		if (wait4(pid, &st, 0, &ru) != pid || !WIFEXITED(st) || WEXITSTATUS(st) != 0) {
			fprintf(stderr, "bench_spawn: %s failed (status 0x%x)\n", argv[2], st);
			return 1;
		}
		wall[i] = now_ms() - t0;
		cpu[i] = ru.ru_utime.tv_sec * 1e3 + ru.ru_utime.tv_usec / 1e3 + ru.ru_stime.tv_sec * 1e3 +
			 ru.ru_stime.tv_usec / 1e3;
		if (ru.ru_maxrss > maxrss)
			maxrss = ru.ru_maxrss;
	}
	qsort(wall, (size_t)n, sizeof *wall, cmp);
	qsort(cpu, (size_t)n, sizeof *cpu, cmp);
	printf("%.2f %.2f %.2f %ld\n", wall[n / 2], wall[0], cpu[n / 2], maxrss);
	return 0;
}
