/*
 * host_common.h -- what the test C hosts fmu_run.c (FMI 2.0) and fmu_run3.c
 * (FMI 3.0) share: reading modelDescription.xml's attributes, unloading a
 * library and checking that it is gone, parsing the command line.
 * HOST_NAME must be defined (the program name in messages) before inclusion.
 */
#ifndef HOST_COMMON_H
#define HOST_COMMON_H

#include <dlfcn.h>
#include <errno.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define DIE(code, ...)                                \
    do {                                              \
        fprintf(stderr, HOST_NAME ": " __VA_ARGS__);  \
        fputc('\n', stderr);                          \
        fflush(stdout);                               \
        exit(code);                                   \
    } while (0)

/* The whole file as a string (malloc'd), or NULL. */
static char *slurp(const char *path)
{
    FILE *fp = fopen(path, "rb");
    if (!fp) return NULL;
    size_t cap = 1 << 16, n = 0;
    char *buf = malloc(cap + 1);
    for (size_t got; buf && (got = fread(buf + n, 1, cap - n, fp)) > 0;) {
        n += got;
        if (n == cap) buf = realloc(buf, (cap *= 2) + 1);
    }
    fclose(fp);
    if (buf) buf[n] = '\0';
    return buf;
}

/* Value of attr="..." in the first element that has it after `after`. */
static int xml_attr(const char *xml, const char *after, const char *attr, char *out, size_t cap)
{
    const char *p = after ? strstr(xml, after) : xml;
    if (!p) return 0;
    char key[128];
    snprintf(key, sizeof key, " %s=\"", attr);
    p = strstr(p, key);
    if (!p) return 0;
    p += strlen(key);
    const char *q = strchr(p, '"');
    if (!q || (size_t)(q - p) >= cap) return 0;
    memcpy(out, p, (size_t)(q - p));
    out[q - p] = '\0';
    return 1;
}

/* dlclose(*lib); returns 1 if the library is really gone from the process afterwards. */
static int unload_library(void **lib, const char *so)
{
    if (!*lib) return 0;
    if (dlclose(*lib) != 0) DIE(1, "dlclose %s: %s", so, dlerror());
    *lib = NULL;
    void *still = dlopen(so, RTLD_NOW | RTLD_NOLOAD);
    if (still) {
        dlclose(still);
        return 0;
    }
    return 1;
}

static double num(const char *s, const char *opt)
{
    char *end;
    errno = 0;
    double d = strtod(s, &end);
    if (errno || end == s || *end) DIE(64, "%s: bad number '%s'", opt, s);
    return d;
}

static uint32_t vr_num(const char *s, char **end, const char *opt)
{
    errno = 0;
    unsigned long u = strtoul(s, end, 10);
    if (errno || *end == s || u > 0xFFFFFFFFul) DIE(64, "%s: bad value reference '%s'", opt, s);
    return (uint32_t)u;
}

static const char *take(int argc, char **argv, int *i)
{
    if (*i + 1 >= argc) DIE(64, "%s needs a value", argv[*i]);
    return argv[++*i];
}

#endif
