// Command mpcsolve sends a parameter vector to the solver server and prints
// the reply as JSON (one line per solve, OpEn's field names).
//
//	mpcsolve [-udp 127.0.0.1:8334 | -tcp 127.0.0.1:8333] [-n K] [-ping] [-timeout 1s] < input
//
// The input (stdin, or the arguments after the flags) is either a JSON
// object {"parameter": [...], "initial_guess": [...] | null, "initial_penalty": x},
// a JSON array (the parameter), or plain numbers separated by spaces,
// commas or newlines (the parameter). -n K solves K times: the first with
// the initial guess (if any), the others warm-started from the server's
// previous solution. An error reply is printed as
// {"type":"Error","code":N,"message":"..."} and exits with status 3; no
// reply or another failure exits with 1.
package main

import (
	"encoding/json"
	"errors"
	"flag"
	"fmt"
	"io"
	"os"
	"strconv"
	"strings"
	"time"

	"mpcclient"
)

type input struct {
	Parameter      []float64 `json:"parameter"`
	InitialGuess   []float64 `json:"initial_guess"`
	InitialPenalty *float64  `json:"initial_penalty"`
}

func parseInput(text string) (input, error) {
	var in input
	t := strings.TrimSpace(text)
	switch {
	case strings.HasPrefix(t, "{"):
		dec := json.NewDecoder(strings.NewReader(t))
		dec.DisallowUnknownFields()
		if err := dec.Decode(&in); err != nil {
			return in, err
		}
	case strings.HasPrefix(t, "["):
		if err := json.Unmarshal([]byte(t), &in.Parameter); err != nil {
			return in, err
		}
	default:
		for _, f := range strings.FieldsFunc(t, func(r rune) bool {
			return r == ' ' || r == '\t' || r == '\n' || r == '\r' || r == ','
		}) {
			v, err := strconv.ParseFloat(f, 64)
			if err != nil {
				return in, fmt.Errorf("not a number: %q", f)
			}
			in.Parameter = append(in.Parameter, v)
		}
	}
	if in.Parameter == nil {
		in.Parameter = []float64{}
	}
	return in, nil
}

func main() {
	udp := flag.String("udp", "", "UDP address of the server (binary protocol; the default)")
	tcp := flag.String("tcp", "", "TCP address of the server (JSON protocol)")
	n := flag.Int("n", 1, "number of solves (the first with the initial guess, the rest warm)")
	ping := flag.Bool("ping", false, "ping first and print the reply")
	timeout := flag.Duration("timeout", time.Second, "reply timeout")
	keyFile := flag.String("key", "", "key file of the server (64 hex digits): sign requests, check replies")
	flag.Parse()
	var key []byte
	if *keyFile != "" {
		k, err := mpcclient.ReadKeyFile(*keyFile)
		if err != nil {
			fmt.Fprintln(os.Stderr, "mpcsolve:", err)
			os.Exit(2)
		}
		key = k
	}
	if *udp != "" && *tcp != "" || *n < 1 || *n > 1000000 {
		fmt.Fprintln(os.Stderr, "mpcsolve: give one of -udp and -tcp; -n between 1 and 1000000")
		os.Exit(2)
	}
	if *udp == "" && *tcp == "" {
		*udp = "127.0.0.1:8334"
	}
	var text string
	if flag.NArg() > 0 {
		text = strings.Join(flag.Args(), " ")
	} else {
		b, err := io.ReadAll(os.Stdin)
		if err != nil {
			fmt.Fprintln(os.Stderr, "mpcsolve:", err)
			os.Exit(2)
		}
		text = string(b)
	}
	in, err := parseInput(text)
	if err != nil {
		fmt.Fprintln(os.Stderr, "mpcsolve: bad input:", err)
		os.Exit(2)
	}

	var solve func(mpcclient.Request) (*mpcclient.Result, error)
	var doPing func() (any, error)
	if *udp != "" {
		c, err := mpcclient.DialUDP(*udp, *timeout)
		if err != nil {
			fmt.Fprintln(os.Stderr, "mpcsolve:", err)
			os.Exit(1)
		}
		defer c.Close()
		c.Key = key
		solve = c.Solve
		doPing = func() (any, error) { return c.Ping() }
	} else {
		c := mpcclient.NewTCP(*tcp, *timeout)
		c.Key = key
		solve = c.Solve
		doPing = func() (any, error) {
			v, err := c.Ping(1)
			return map[string]int32{"Pong": v}, err
		}
	}
	out := json.NewEncoder(os.Stdout)
	fail := func(err error) {
		var se *mpcclient.ServerError
		if errors.As(err, &se) {
			out.Encode(struct {
				Type    string `json:"type"`
				Code    int    `json:"code"`
				Message string `json:"message"`
			}{"Error", se.Code, se.Message})
			os.Exit(3)
		}
		fmt.Fprintln(os.Stderr, "mpcsolve:", err)
		os.Exit(1)
	}
	if *ping {
		p, err := doPing()
		if err != nil {
			fail(err)
		}
		out.Encode(p)
	}
	req := mpcclient.Request{Parameter: in.Parameter, InitialGuess: in.InitialGuess, InitialPenalty: in.InitialPenalty}
	for i := 0; i < *n; i++ {
		r, err := solve(req)
		if err != nil {
			fail(err)
		}
		out.Encode(r)
		req.InitialGuess, req.InitialPenalty = nil, nil
	}
}
